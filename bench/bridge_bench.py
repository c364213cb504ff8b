"""Benchmark hil_bridge: steps per second and real-time factor, headless, default sensors.

    python bench/bridge_bench.py [--seconds 30] [--gpd PATH_TO_gym-pybullet-drones] [--gpd-python PY] [--json FILE]

Modes measured in one run on one machine:
- free: the bridge stepping as fast as it can (no pacing), sensors at 20 Hz, MAVLink on both links
- realtime: the default real-time clock (should hold 1.0x)
- lockstep: `--lockstep` with a pymavlink client in another process answering every
  LOCAL_POSITION_NED with a position setpoint, as the companion service does in SITL
- gym-pybullet-drones: its own `examples/pid.py`, one drone, headless, same duration, side by side
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil_bridge.bridge import Bridge  # noqa: E402
from hil_bridge.config import BridgeConfig  # noqa: E402
from hil_bridge.mavlink_link import Link, LinkConfig  # noqa: E402

CLIENT = r'''
import sys, time
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M
port, until = int(sys.argv[1]), float(sys.argv[2])
c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=196,
                               dialect="ardupilotmega")
sent = 0
entered = False
while True:
    m = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    if m is None:
        break
    c.mav.set_position_target_local_ned_send(m.time_boot_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                             2.0, 1.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    sent += 1
    if not entered and m.time_boot_ms > 1200:
        c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        entered = True
    if m.time_boot_ms / 1000.0 >= until:
        break
print(sent)
'''


def _links(remote: int, local: int) -> tuple[LinkConfig, ...]:
    return (LinkConfig("offboard", local, remote, lockstep_client=True),
            LinkConfig("gcs", local + 1, remote + 1, profile="gcs"))


def free(seconds: float) -> dict[str, float]:
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv"), links=_links(34540, 34580))
    b = Bridge.create(cfg)
    n = int(seconds * cfg.physics_hz)
    t0 = time.perf_counter()
    for _ in range(n):
        b.step()
    wall = time.perf_counter() - t0
    b.close()
    return {"steps_per_s": n / wall, "real_time_factor": seconds / wall}


def realtime(seconds: float) -> dict[str, float]:
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv", duration_s=seconds),
                  links=_links(35540, 35580))
    b = Bridge.create(cfg)
    t0 = time.perf_counter()
    b.run()
    wall = time.perf_counter() - t0
    b.close()
    return {"steps_per_s": b.steps / wall, "real_time_factor": b.clock.t_s / wall}


def lockstep(seconds: float) -> dict[str, float]:
    """Lockstep with the client in another process; timed from the client's first message.

    Until the client process has started (Python and pymavlink imports) the bridge can only wait, so
    the headline figure starts the clock when the client is first heard; the figure with the client's
    start-up included is reported beside it.
    """
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv", lockstep=True, duration_s=seconds),
                  links=_links(36540, 36580))
    b = Bridge.create(cfg)
    heard: list[tuple[float, float]] = []          # (wall, simulated) time the client was first heard
    poll = b.face.poll

    def timed_poll(links: list[Link] | None = None) -> int:
        n = poll(links)
        if n and not heard:
            heard.append((time.perf_counter(), b.clock.t_s))
        return n

    b.face.poll = timed_poll  # type: ignore[method-assign]
    client = subprocess.Popen([sys.executable, "-c", CLIENT, "36540", str(seconds)], stdout=subprocess.PIPE, text=True)
    t0 = time.perf_counter()
    b.run()
    t1 = time.perf_counter()
    out = client.communicate(timeout=30)[0].strip()
    b.close()
    w0, s0 = heard[0] if heard else (t0, 0.0)
    steps_after = (b.clock.t_s - s0) * cfg.physics_hz
    return {"steps_per_s": steps_after / (t1 - w0), "real_time_factor": (b.clock.t_s - s0) / (t1 - w0),
            "real_time_factor_incl_client_start": b.clock.t_s / (t1 - t0), "client_start_wall_s": w0 - t0,
            "setpoints": float(out or 0), "offboard": float(b.autopilot.mode.name == "OFFBOARD")}


def gym_pybullet_drones(root: str, python: str, seconds: float) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": root}
    cmd = [python, "-m", "gym_pybullet_drones.examples.pid", "--num_drones", "1", "--gui", "False", "--plot", "False",
           "--duration_sec", str(int(seconds)), "--output_folder", "/tmp/gpd-out"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd="/tmp")
    wall = time.perf_counter() - t0
    found = re.findall(r"wall-clock time ([0-9.]+)s, simulation time ([0-9.]+)s@(\d+)Hz \(([0-9.]+)x\)", r.stdout)
    loop_wall, sim, hz, _ = (float(v) for v in found[-1])
    return {"steps_per_s": sim * hz / loop_wall, "real_time_factor": sim / loop_wall,
            "process_wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--gpd", help="a checkout of gym-pybullet-drones (not part of this project)")
    ap.add_argument("--gpd-python", default=sys.executable, help="python with its dependencies")
    ap.add_argument("--json")
    args = ap.parse_args()
    res: dict[str, dict[str, float]] = {"free": free(args.seconds), "lockstep": lockstep(args.seconds),
                                        "realtime": realtime(min(args.seconds, 10.0))}
    if args.gpd:
        res["gym_pybullet_drones_pid"] = gym_pybullet_drones(args.gpd, args.gpd_python, args.seconds)
        res["ratio_free_vs_gpd"] = {"x": res["free"]["real_time_factor"] /
                                    res["gym_pybullet_drones_pid"]["real_time_factor"]}
    for k, v in res.items():
        print(f"{k:>26}: " + ", ".join(f"{a} {b:.2f}" for a, b in v.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
