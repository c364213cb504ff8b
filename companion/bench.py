"""`companion bench planner`: per-tick planner timings and the fast harness's real-time factor; `companion bench
depth`: one depth-camera frame from Zenoh's bytes to tracked obstacles.

Timings are wall-clock per plan() call over a seeded, fixed set of states and obstacle fields, so
two runs on one machine compare like for like; report them side by side, not against a constant.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.core.camera import Intrinsics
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


DEPTH_FRAMES_HZ = 30.0


def _depth_scene(intr: Intrinsics, rng: np.random.Generator) -> NDArray[np.uint16]:
    """A level camera 1 m up: the ground below the horizon, a wall 3 m ahead across the left third, a post
    5 m ahead right of centre; D435-like noise (0.004 z^2) and 2 % dropouts; 16UC1 in mm."""
    rays = intr.rays()
    z = np.full(rays.shape[:2], np.nan)
    down = rays[..., 1] > 1e-6                   # optical y points down: these rays meet the ground
    z[down] = 1.0 / rays[..., 1][down]
    z[:, : intr.width_px // 3] = np.fmin(z[:, : intr.width_px // 3], 3.0)
    post = slice(intr.width_px // 2 + 8, intr.width_px // 2 + 14)
    z[:, post] = np.fmin(z[:, post], 5.0)
    z = z + rng.normal(0.0, 1.0, z.shape) * 0.004 * z * z
    bad = ~(z <= 10.0) | (rng.uniform(size=z.shape) < 0.02)
    return np.where(bad, 0, np.rint(np.nan_to_num(z) * 1000.0)).astype(np.uint16)


def bench_depth(frames: int = 2000, seed: int = 0) -> dict[str, Any]:
    """One depth frame at the default working size (a D435's 848 x 480 decimated to 106 x 60), from the bytes
    Zenoh hands over (sensor_msgs/msg/Image, 16UC1) to tracked obstacles: decoded, placed with the pose at its
    stamp, deprojected, the ground left out, voxel-clustered and folded into the tracker
    (companion.service.depth: stored, then folded as the tick does), at 30 frames a second of simulated time."""
    from companion.core import ros2
    from companion.perception.depth import DepthInputConfig
    from companion.perception.tracker import Tracker
    from companion.service.depth import DepthInput, store_depth
    from companion.service.fusion import VehicleView
    from companion.service.ranges import fold_arrived

    rng = np.random.default_rng(seed)
    intr = Intrinsics.from_fov(848, 480, 87.0, 58.0).decimated(8)
    now = [0.0]
    view = VehicleView(1, 1, Tracker(), lambda: now[0])
    view.pos_m = np.array([0.0, 0.0, 1.0])
    cam = DepthInput(DepthInputConfig(enabled=True, stamp_clock="autopilot"), intr=intr)
    view.depth = cam
    payloads = [ros2.encode_depth_image(0, "camera_depth_optical_frame", _depth_scene(intr, rng)) for _ in range(16)]
    samples = np.empty(frames)
    points = np.empty(frames)
    tracks = np.empty(frames)
    clock = time.perf_counter_ns
    for i in range(-50, frames):                 # 50 frames of warm-up
        t = (i + 50) / DEPTH_FRAMES_HZ
        now[0] = t
        view.sim_ms = round(t * 1000)
        cam.poses.add(t, view.pos_m, view.quat)
        data = payloads[i % len(payloads)]
        t0 = clock()
        frame = ros2.decode_depth_image(data)
        frame = ros2.DepthFrame(t, frame.frame_id, frame.depth_m)     # stamped now (the payloads are reused)
        store_depth(view, cam, frame)           # as on arrival, then as the next tick folds it
        fold_arrived(view)
        dt = clock() - t0
        if i >= 0:
            samples[i] = dt / 1000.0
            points[i] = len(view.points["depth_image"][0])
            tracks[i] = len(view.tracker.pos)
    return {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
                        "processor": platform.processor() or platform.machine()},
            "size_px": [intr.width_px, intr.height_px], "frames": frames, "rate_hz": DEPTH_FRAMES_HZ,
            "frame_us": {"p50": float(np.percentile(samples, 50)), "p99": float(np.percentile(samples, 99)),
                         "mean": float(samples.mean())},
            "points_per_frame": float(points.mean()), "tracks": float(tracks.mean()),
            "dropped": int(view.dropped["depth_image"])}


def format_depth_bench(data: dict[str, Any]) -> str:
    w, h = data["size_px"]
    f = data["frame_us"]
    return (f"depth frame {w} x {h}, Zenoh bytes -> tracked obstacles, {data['frames']} frames: "
            f"p50 {f['p50']:.0f} us, p99 {f['p99']:.0f} us, mean {f['mean']:.0f} us\n"
            f"{data['points_per_frame']:.0f} points a frame above the ground, {data['tracks']:.0f} tracks, "
            f"{data['dropped']} frames dropped")
