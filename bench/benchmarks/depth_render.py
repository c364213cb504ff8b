"""The simulated depth camera's two ways of rendering, at the same working size: PyBullet's depth buffer
(getCameraImage, ER_TINY_RENDERER, headless: hil_bridge.depth, what the bridge uses) against batched rays.

    python bench/benchmarks/depth_render.py [--frames 200] [--scenario random-dense] [--json FILE]

The vehicle flies the scenario's straight line from start to goal at its start height, level, facing the goal;
each frame renders one pose along it both ways. Timed: one frame's depth in metres along the optical axis, from
the vehicle's pose (buffer: getCameraImage and the buffer turned into metres; rays: their pruning and the
batch). Fidelity: over the pixels both see within range, the depths' median and 99th-percentile difference and
the share of pixels one sees and the other does not. Both use the default camera (848 x 480 at 87 x 58
degrees, decimated by 8: 106 x 60, range 0.2-10 m, 0.1 m ahead of the centre).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]   # bench/<folder>/this.py -> the repository
sys.path.insert(0, str(ROOT))

import pybullet as pb  # noqa: E402

from companion.core.camera import optical_to_body  # noqa: E402
from companion.core.frames import euler_to_quat, quat_to_rows  # noqa: E402
from companion.vehicle.airframe import load_airframe  # noqa: E402
from companion.world.scenario import load_scenario  # noqa: E402
from hil_bridge.body import RigidState  # noqa: E402
from hil_bridge.depth import DepthCamera, DepthConfig  # noqa: E402
from hil_bridge.physics import Physics  # noqa: E402
from hil_bridge.sensors import cast  # noqa: E402


def _pose(t_s: float, pos: np.ndarray, yaw: float) -> RigidState:
    q = euler_to_quat(0.0, 0.0, yaw)
    rows = quat_to_rows(*q.tolist())
    return RigidState(t_s, tuple(pos.tolist()), (0.0, 0.0, 0.0), tuple(q.tolist()), (0.0, 0.0, 0.0),
                      (0.0, 0.0, yaw), [list(r) for r in rows])


def _ray_depth(cam: DepthCamera, st: RigidState, physics: Physics) -> np.ndarray:
    """The same camera by rays: one through each working pixel's centre from the lens, cast as the bridge's
    rangefinders cast theirs (hil_bridge.sensors.cast: the rays that can hit nothing are not cast), the range
    turned into depth along the optical axis (NaN: no hit within range)."""
    cfg, intr = cam.cfg, cam.intr
    rays = intr.rays().reshape(-1, 3)
    norm = np.sqrt(np.add.reduce(rays * rays, axis=1))
    rot = np.array(st.rows)
    dirs = (rays / norm[:, None]) @ (rot @ optical_to_body(cfg.mount_rpy_deg)).T
    origin = st.pos_m + rot @ np.array(cfg.mount_m)
    n = len(rays)
    r = cast(physics, origin, dirs, np.full(n, cfg.min_range_m), np.full(n, cfg.max_range_m), clear_of_body=True)
    return (r / norm).reshape(intr.height_px, intr.width_px)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--scenario", default="random-dense")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    ph = Physics(sc, load_airframe(), spawn_on_ground=False)
    cfg = DepthConfig(enabled=True)
    cam = DepthCamera(cfg, ph.cid)
    start, goal = np.array(sc.start_m), np.array(sc.goal_m)
    yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
    poses = [_pose(i / 30.0, start + (goal - start) * (i / max(args.frames - 1, 1)) * [1, 1, 0], yaw)
             for i in range(args.frames)]
    clock = time.perf_counter_ns
    times: dict[str, list[float]] = {"rays": [], "buffer": []}
    diffs, only_one, both = [], 0, 0
    for st in poses[:5]:                           # warm-up
        cam.depth_m(st)
        _ray_depth(cam, st, ph)
    for st in poses:
        t0 = clock()
        b = cam.depth_m(st)
        t1 = clock()
        a = _ray_depth(cam, st, ph)
        t2 = clock()
        times["buffer"].append((t1 - t0) / 1e3)
        times["rays"].append((t2 - t1) / 1e3)
        sa, sb = np.isfinite(a), np.isfinite(b)
        diffs.append(np.abs(a - b)[sa & sb])
        only_one += int(np.count_nonzero(sa ^ sb))
        both += int(np.count_nonzero(sa | sb))
    ph.close()
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    out = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "pybullet": pb.getAPIVersion(),
                    "processor": platform.processor() or platform.machine()},
        "scenario": sc.name, "frames": args.frames,
        "size_px": [cam.intr.width_px, cam.intr.height_px],
        "frame_us": {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                         "mean": float(np.mean(v))} for k, v in times.items()},
        "fidelity": {"median_abs_diff_m": float(np.median(d)) if len(d) else None,
                     "p99_abs_diff_m": float(np.percentile(d, 99)) if len(d) else None,
                     "seen_by_one_only": only_one / max(both, 1)},
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
