"""`companion bench planner`: per-tick planner timings and the fast harness's real-time factor.

Timings are wall-clock per plan() call over a seeded, fixed set of states and obstacle fields, so
two runs on one machine compare like for like; report them side by side, not against a constant.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np

from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.eval.harness import fly
from companion.planning import make_planner
from companion.world.scenario import load_scenario

PLANNERS = ("apf", "apf-arc", "apf-cc", "apf-cc-3d")
OBSTACLE_COUNTS = (10, 100, 1000)
HARNESS_SCENARIO = {"apf": "line-of-obstacles", "apf-arc": "line-of-obstacles",
                    "apf-cc": "line-of-obstacles", "apf-cc-3d": "over-line-3d"}
HARNESS_PRESET = {"apf": "thesis-apf-line", "apf-arc": "thesis-apf-line", "apf-cc": "thesis-apf-cc",
                  "apf-cc-3d": "thesis-apf-cc-3d"}
TARGETS = {"apf-cc-3d@100 p99 us": 250.0, "harness real-time factor": 30.0}
HARNESS_FLIGHTS = 5      # the harness figure is the median over this many identical flights


def _field(n: int, rng: np.random.Generator) -> Obstacles:
    """n obstacles within 20 m of the vehicle (all inside d_rep = 40 m), a third of them moving."""
    pos = rng.uniform([-20, -20, 0.2], [20, 20, 4.0], size=(n, 3))
    vel = np.where(rng.uniform(size=(n, 1)) < 1 / 3, rng.uniform(-0.6, 0.6, size=(n, 3)), 0.0)
    rad = rng.uniform(0.1, 0.6, size=n)
    return Obstacles(pos, vel, rad, rng.uniform(0.1, 1.5, size=n))


def time_planner(name: str, n_obstacles: int, ticks: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    planner = make_planner(name)
    obstacles = _field(n_obstacles, rng)
    states = [VehicleState.at(rng.uniform([-1, -1, 0.8], [1, 1, 1.5]), rng.uniform(-0.5, 0.5, 3))
              for _ in range(64)]
    goal = np.array([0.0, 5.0, 1.0])
    prev: Setpoint | None = None
    for s in states:                      # warm-up
        prev = planner.plan(s, obstacles, goal, prev)
    samples = np.empty(ticks)
    clock = time.perf_counter_ns
    for i in range(ticks):
        s = states[i % len(states)]
        t0 = clock()
        prev = planner.plan(s, obstacles, goal, prev)
        samples[i] = (clock() - t0) / 1000.0
    return {"p50_us": float(np.percentile(samples, 50)), "p99_us": float(np.percentile(samples, 99)),
            "mean_us": float(samples.mean())}


def bench_planner(ticks: int = 2000, seed: int = 0, flights: int = HARNESS_FLIGHTS) -> dict[str, Any]:
    """Per-tick timings of every planner, and the harness's real-time factor: the median of `flights`
    identical flights (a shared machine slows single runs by several percent), each one listed."""
    if flights < 1:
        raise ValueError(f"flights={flights!r} must be >= 1")
    timings: dict[str, dict[str, dict[str, float]]] = {}
    for name in PLANNERS:
        timings[name] = {str(n): time_planner(name, n, ticks if n < 1000 else max(ticks // 4, 50), seed)
                         for n in OBSTACLE_COUNTS}
    harness: dict[str, dict[str, Any]] = {}
    for name in PLANNERS:
        sc = load_scenario(HARNESS_SCENARIO[name])
        runs = [fly(sc, make_planner(name, HARNESS_PRESET[name])) for _ in range(flights)]
        res = runs[int(np.argsort([r.wall_s for r in runs])[len(runs) // 2])]     # the median flight
        harness[name] = {"scenario": sc.name, "sim_s": res.sim_s, "wall_s": res.wall_s,
                         "real_time_factor": res.real_time_factor, "planner_hz": 240.0,
                         "reached_goal": res.metrics.reached_goal, "flights": flights,
                         "real_time_factors": [r.real_time_factor for r in runs]}
    return {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "numpy": np.__version__, "processor": platform.processor() or platform.machine()},
            "planner_us": timings, "harness": harness, "targets": TARGETS,
            "checks": {"apf-cc-3d@100 p99 us": timings["apf-cc-3d"]["100"]["p99_us"],
                       "harness real-time factor (min over planners)":
                           min(h["real_time_factor"] for h in harness.values())}}


def format_planner_bench(data: dict[str, Any]) -> str:
    lines = ["planner      obstacles     p50 us     p99 us    mean us"]
    for name, by_n in data["planner_us"].items():
        for n, t in by_n.items():
            lines.append(f"{name:<12} {n:>9} {t['p50_us']:>10.1f} {t['p99_us']:>10.1f} {t['mean_us']:>10.1f}")
    lines.append("")
    lines.append("harness (240 Hz physics and planner)   scenario              real-time factor (median; all flights)")
    for name, h in data["harness"].items():
        each = ", ".join(f"{f:.1f}" for f in h["real_time_factors"])
        lines.append(f"{name:<38} {h['scenario']:<21} {h['real_time_factor']:>8.1f}x  ({each})")
    lines.append("")
    c = data["checks"]
    lines.append(f"apf-cc-3d, 100 obstacles, p99: {c['apf-cc-3d@100 p99 us']:.1f} us (target <= 250 us)")
    lines.append(f"harness real-time factor, slowest planner: "
                 f"{c['harness real-time factor (min over planners)']:.1f}x (target >= 30x)")
    return "\n".join(lines)
