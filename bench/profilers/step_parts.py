"""Where the bridge's wall time goes in lockstep with the real service, part by part, in situ.

    python bench/profilers/step_parts.py [--seconds 30] [--scenario line-of-obstacles] [--planner apf-cc] [--runs 3]
                               [--json FILE]

bench/profilers/step_cost.py counts a step's instructions with the service replaced by an in-process client, and
bench/profilers/tick_cost.py the service's tick on a recorded stream; neither says which process sets the pace when
both run, nor what a part costs amid the rest (a part timed alone in a loop runs two to four times faster
than between the others, whose code and data evict its own from the caches). This runs
`bridge_bench.lockstep_service` (the bridge in this process, `companion run` in another) with a wall-clock
timer around each part of the bridge's step and around its waits, and prints per simulated step:

- each part (`Bridge.step` and, inside it, the state read, the scan, the MAVLink publication, the autopilot,
  the ground-truth row, the physics step, ...) and the reads of the service's answers (`MavlinkFace.poll`);
- how long the bridge waited for the service once the service had spoken (`wait`): when that is a small
  share of the wall, the bridge, not the service, sets the real-time factor.

The timers add about half a microsecond to every call they wrap (some 7 a step), so the real-time factor is
a little below bridge_bench's; compare parts within one run, and runs of two trees alternated.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]   # bench/<folder>/this.py -> the repository
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench" / "benchmarks"))   # bridge_bench is in bench/benchmarks/

import bridge_bench  # noqa: E402

import hil_bridge.bridge as bridge_mod  # noqa: E402
from hil_bridge.autopilot import Autopilot  # noqa: E402
from hil_bridge.body import Body  # noqa: E402
from hil_bridge.groundtruth import GroundTruthLog  # noqa: E402
from hil_bridge.mavlink_face import MavlinkFace  # noqa: E402
from hil_bridge.physics import Physics  # noqa: E402
from hil_bridge.sensors import Sensors  # noqa: E402

# (class, method, the part's name): Bridge.step is the whole step; the rest run inside it but for poll
PARTS: tuple[tuple[type, str, str], ...] = (
    (bridge_mod.Bridge, "step", "step"),
    (Body, "state", "state read"),
    (Sensors, "scan", "scan (rays)"),
    (MavlinkFace, "publish", "MAVLink publication"),
    (MavlinkFace, "apply_due", "setpoints due"),
    (Body, "contacts", "contacts"),
    (Autopilot, "update", "autopilot"),
    (GroundTruthLog, "write", "ground-truth row"),
    (Physics, "step_all", "physics step"),
    (MavlinkFace, "poll", "answer reads"),
)


@contextlib.contextmanager
def timed_parts() -> Iterator[tuple[dict[str, float], Counter[str]]]:
    """Every part in PARTS and the bridge's waits timed (seconds, calls) while the block runs; restored after."""
    spent: dict[str, float] = defaultdict(float)
    calls: Counter[str] = Counter()
    clock = time.perf_counter
    saved: list[tuple[Any, str, Any]] = []
    bridges: list[Any] = []

    def timer(fn: Callable[..., Any], name: str) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += clock() - t0
                calls[name] += 1
        return run

    def noting(fn: Callable[..., Any]) -> Callable[..., Any]:
        def step(self: Any) -> Any:
            if not bridges:
                bridges.append(self)
            return fn(self)
        return step

    wait = bridge_mod.wait_readable

    def waiting(socks: list[Any], timeout_s: float, spin_s: float) -> list[Any]:
        t0 = clock()
        ready = wait(socks, timeout_s, spin_s)
        if bridges and all(u.face.heard_client for u in bridges[0].units):     # after the service first spoke
            spent["wait"] += clock() - t0
            calls["wait"] += 1
        return ready

    for cls, method, name in PARTS:
        saved.append((cls, method, cls.__dict__[method]))
        wrapped = timer(cls.__dict__[method], name)
        setattr(cls, method, noting(wrapped) if name == "step" else wrapped)
    saved.append((bridge_mod, "wait_readable", wait))
    bridge_mod.wait_readable = waiting  # type: ignore[assignment]
    try:
        yield spent, calls
    finally:
        for owner, name, orig in saved:
            setattr(owner, name, orig)


def measure(seconds: float = 30.0, scenario: str = "line-of-obstacles", planner: str = "apf-cc",
            ports: tuple[int, int] | None = None) -> dict[str, Any]:
    """One lockstep flight with the parts timed: the real-time factor, the wall from the service's first message,
    each part's wall per simulated step (us) and its share of that wall."""
    with timed_parts() as (spent, calls):
        r = bridge_bench.lockstep_service(seconds, planner=planner, scenario=scenario, ports=ports)
    steps = calls["step"]
    wall_s = seconds / r["real_time_factor"]          # from the service's first message to the end
    per_step = {name: spent[name] / steps * 1e6 for name in [p[2] for p in PARTS] + ["wait"]}
    return {"real_time_factor": r["real_time_factor"], "wall_s": wall_s, "steps": steps,
            "wall_per_step_us": wall_s / steps * 1e6, "parts_us_per_step": per_step,
            "share_of_wall": {k: v * 1e-6 * steps / wall_s for k, v in per_step.items()},
            "offboard": r["offboard"], "goal_distance_m": r["goal_distance_m"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--scenario", default="line-of-obstacles")
    ap.add_argument("--planner", default="apf-cc")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", help="write every run and the medians here")
    args = ap.parse_args()
    runs = [measure(args.seconds, args.scenario, args.planner) for _ in range(args.runs)]
    names = list(runs[0]["parts_us_per_step"])
    med = {k: statistics.median(r["parts_us_per_step"][k] for r in runs) for k in names}
    print(f"lockstep with the service, {args.scenario}, {args.planner}: "
          f"{statistics.median(r['real_time_factor'] for r in runs):.1f}x (median of {args.runs}; timers on), "
          f"{statistics.median(r['wall_per_step_us'] for r in runs):.1f} us of wall a simulated step")
    for k in names:
        share = statistics.median(r["share_of_wall"][k] for r in runs)
        print(f"  {k:22s} {med[k]:7.1f} us a step  {share:6.1%} of the wall")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "median_us_per_step": med}, indent=1) + "\n")


if __name__ == "__main__":
    main()
