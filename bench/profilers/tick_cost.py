"""The service's cost per tick in instructions, and a fingerprint of everything it sent, on a recorded flight.

    python bench/profilers/tick_cost.py [--stream FILE] [--scenario line-of-obstacles] [--planner apf-cc] [--callgrind]

The service's half of bench/profilers/step_cost.py. In lockstep SITL the service's work per state period matters as much
as the bridge's five steps (the two overlap; a period costs the larger), and wall-clock figures on a shared
2-core machine move by tens of percent from one minute to the next, so a change to the tick is measured here in
instructions. First (when FILE does not exist) a real lockstep flight is recorded: this process runs the bridge
and `companion run` flies the scenario's goal in another process, and every datagram the bridge sends the
service is kept, with the simulated time it went out at. Then the stream is replayed into a service built in
this process (Service.create, its UDP reader taken off the loop): each datagram goes through the link's parser
and the vehicle view as it would from the socket, so every state message ticks, and what the service sends is
caught instead of sent. The fingerprint is an md5 over the sent messages (id and payload, sequence numbers and
heartbeats left out: those follow the wall clock); two trees that print the same fingerprint for one stream
answer every state the same to the bit, so they fly the same lockstep flight. A recording run also checks that
the replay is faithful: the setpoints the live service sent are the replay's (its commands before the first
stamped setpoint may differ: the bridge repeats its first states on the wall clock until the service speaks).

`--callgrind` replays under valgrind twice (up to the first planned tick, and to the last) and prints the
difference per tick: the flight's ticks alone, start-up, imports and the hold at the goal dropped out. Without it the
replay runs --runs times and prints its wall time per tick (median), a rougher figure.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]   # bench/<folder>/this.py -> the repository
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench" / "benchmarks"))   # bridge_bench is in bench/benchmarks/

from bridge_bench import service_toml  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from hil_bridge.bridge import Bridge  # noqa: E402
from hil_bridge.config import BridgeConfig  # noqa: E402
from hil_bridge.mavlink_link import LinkConfig  # noqa: E402

REMOTE, LOCAL = 39540, 39580        # the service's port, the bridge's offboard port
_HEAD = struct.Struct("<dI")        # a recorded datagram: the simulated time it went out at, its length


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _digests(msgs: list[Any]) -> list[bytes]:
    """Each message but heartbeats as its id and payload (sequence numbers follow the wall-clock heartbeats)."""
    return [struct.pack("<I", m.get_msgId()) + bytes(m.get_payload()) for m in msgs if m.get_type() != "HEARTBEAT"]


SETPOINTS = frozenset({M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET})


def setpoints(digests: list[bytes]) -> list[bytes]:
    """The setpoints among _digests, a repeat of the one before dropped (the answer the service sends again when
    the bridge, waiting in vain on the wall clock, repeats a state)."""
    out: list[bytes] = []
    for d in digests:
        if struct.unpack_from("<I", d)[0] in SETPOINTS and (not out or out[-1] != d):
            out.append(d)
    return out


def record(path: Path, scenario: str, planner: str, seconds: float,
           ports: tuple[int, int, int] = (REMOTE, LOCAL, LOCAL + 1)) -> tuple[int, list[bytes]]:
    """Fly the scenario in lockstep with a real service; keep every datagram the bridge sent it. Returns their
    number and what the bridge heard from the service (_digests), which a faithful replay sends too."""
    from companion.world.scenario import load_scenario

    sc = load_scenario(scenario)
    remote, local, local_gcs = ports          # the service's port, the bridge's offboard and GCS ports
    links = (LinkConfig("offboard", local, remote, lockstep_client=True),
             LinkConfig("gcs", local_gcs, remote + 1, profile="gcs"))
    work = Path(tempfile.mkdtemp(prefix="tick-cost-"))
    cfg = replace(BridgeConfig(scenario=scenario, ground_truth=str(work / "gt.csv"), lockstep=True,
                               duration_s=seconds, motion_start="offboard",
                               params=(("MIS_TAKEOFF_ALT", sc.start_m[2]),)), links=links)
    b = Bridge.create(cfg)
    link = b.face.links[0]
    kept: list[bytes] = []
    send = link.send_bytes

    def keep(buf: bytes) -> None:
        kept.append(_HEAD.pack(b.clock.t_s, len(buf)) + bytes(buf))
        send(buf)

    link.send_bytes = keep  # type: ignore[method-assign]
    heard: list[bytes] = []
    receive = link.receive

    def hear() -> list[Any]:
        msgs = receive()
        heard.extend(_digests(msgs))
        return msgs

    link.receive = hear  # type: ignore[method-assign]
    svc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config",
                            str(service_toml(work, scenario, planner, remote))], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        b.run()
    finally:
        svc.send_signal(signal.SIGINT)
        svc.wait(30)
        b.close()
    path.write_bytes(b"".join(kept))
    return len(kept), heard


def load(path: Path) -> list[tuple[float, bytes]]:
    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        t, n = _HEAD.unpack_from(data, i)
        i += _HEAD.size
        out.append((t, data[i:i + n]))
        i += n
    return out


class _Catch:
    """Stands in for the service's UDP socket: what it sends is kept, not sent."""

    def __init__(self) -> None:
        self.out: list[bytes] = []

    def sendto(self, buf: bytes, peer: Any) -> int:
        self.out.append(bytes(buf))
        return len(buf)


def replay(stream: list[tuple[float, bytes]], upto: int, scenario: str, planner: str) -> dict[str, Any]:
    """Feed the first `upto` datagrams to an in-process service; its fingerprint, ticks and wall time."""
    from companion.config import load_service_config
    from companion.service import Service

    work = Path(tempfile.mkdtemp(prefix="tick-cost-replay-"))
    cfg = load_service_config(str(service_toml(work, scenario, planner, _free_port())))   # never sent to

    async def main() -> dict[str, Any]:
        svc = await Service.create(cfg)
        link: Any = svc.link
        asyncio.get_running_loop().remove_reader(link._sock.fileno())
        catch = _Catch()
        link._sink.sock = catch
        handle, accept = svc.receive, link.accept_datagram
        t0 = time.perf_counter()
        for _, data in stream[:upto]:
            for msg in accept(data, ("127.0.0.1", LOCAL), time.monotonic()):   # (its first heartbeat adopts it)
                handle(msg)
        wall = time.perf_counter() - t0
        ticks = svc.stats.ticks
        svc.close()
        parser = M.MAVLink(None)
        sent = _digests([m for buf in catch.out for m in parser.parse_buffer(buf) or []])
        return {"fingerprint": hashlib.md5(b"".join(sent)).hexdigest(), "ticks": ticks, "wall_s": wall,
                "sent": sent, "log": cfg.log.path}

    return asyncio.run(main())


def _planned_span(work_log: Path) -> tuple[float, float]:
    """The flight: the first planned tick to the last (the hold at the goal after it is left out)."""
    ts = [float(r["t_s"]) for r in map(json.loads, work_log.read_text().splitlines())
          if r.get("reason") == "ok" and r.get("setpoint") is not None]
    if not ts:
        raise SystemExit("tick_cost: the recorded flight never planned")
    return ts[0], ts[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stream", default="/tmp/tick-cost.stream", help="the recorded datagrams (recorded if absent)")
    ap.add_argument("--scenario", default="line-of-obstacles")
    ap.add_argument("--planner", default="apf-cc")
    ap.add_argument("--seconds", type=float, default=14.0, help="simulated seconds to record")
    ap.add_argument("--from-s", type=float, default=None, help="the span counted from (default: the first plan)")
    ap.add_argument("--to-s", type=float, default=None, help="its end (default: the last planned tick)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--callgrind", action="store_true")
    ap.add_argument("--upto", type=int, help=argparse.SUPPRESS)   # one replay of that many datagrams (callgrind)
    args = ap.parse_args()
    path = Path(args.stream)
    heard = None
    if not path.exists():
        n, heard = record(path, args.scenario, args.planner, args.seconds)
        print(f"recorded {n} datagrams to {path}", file=sys.stderr)
    stream = load(path)
    if args.upto is not None:
        r = replay(stream, args.upto, args.scenario, args.planner)
        print(json.dumps({k: v for k, v in r.items() if k != "sent"}))
        return
    full = replay(stream, len(stream), args.scenario, args.planner)
    print(f"fingerprint {full['fingerprint']}  ticks {full['ticks']}  messages sent {len(full['sent'])}")
    if heard is not None:       # the replay answers as the live service did (the bridge stopped reading first)
        live, again = setpoints(heard), setpoints(full["sent"])
        print(f"the live service's {len(live)} setpoints are the replay's first: {again[:len(live)] == live}")
    span = _planned_span(Path(full["log"]))
    t_from = span[0] if args.from_s is None else args.from_s
    t_to = span[1] if args.to_s is None else args.to_s
    a = next(i for i, (t, _) in enumerate(stream) if t >= t_from)
    z = next((i for i, (t, _) in enumerate(stream) if t > t_to), len(stream))
    if args.callgrind:
        counts, ticks = [], []
        with tempfile.TemporaryDirectory() as tmp:
            for n in (a, z):
                cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.{n}", sys.executable, __file__,
                       "--stream", str(path), "--scenario", args.scenario, "--planner", args.planner,
                       "--upto", str(n)]
                res = subprocess.run(cmd, capture_output=True, text=True, check=True)
                m = re.search(r"Collected : ([\d,]+)", res.stderr)
                if m is None:
                    raise SystemExit("tick_cost: no instruction count in valgrind's output:\n" + res.stderr[-2000:])
                counts.append(int(m.group(1).replace(",", "")))
                ticks.append(json.loads(res.stdout.strip().splitlines()[-1])["ticks"])
        per = (counts[1] - counts[0]) / (ticks[1] - ticks[0])
        print(f"{per / 1e3:.1f}k instructions a tick over {ticks[1] - ticks[0]} ticks "
              f"(t = {t_from:.2f} .. {t_to:.2f} s)")
        return
    walls = []
    for _ in range(args.runs):
        r0, r1 = replay(stream, a, args.scenario, args.planner), replay(stream, z, args.scenario, args.planner)
        walls.append((r1["wall_s"] - r0["wall_s"]) / (r1["ticks"] - r0["ticks"]))
    walls.sort()
    print(f"{walls[len(walls) // 2] * 1e6:.1f} us a tick (median of {args.runs}; t = {t_from:.2f} .. "
          f"{t_to:.2f} s)")


if __name__ == "__main__":
    main()
