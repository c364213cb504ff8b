"""A depth camera's view of flat ground is not obstacles: far returns lifted by the estimate's height error and
a degree of attitude error fall under the ground threshold that rises with distance; a real obstacle stands."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig, load_service_config
from companion.core import frames
from companion.core.camera import Intrinsics
from companion.perception.depth import DepthInputConfig
from companion.service.depth import DepthFrame
from tests.camera_helpers import camera_service

INTR = Intrinsics.from_fov(106, 60, 87.0, 58.0)
LENS_M = 1.0          # the lens's true height above the ground


def _ground(pitch_down_rad: float, box_at_m: float | None = None, box_top_m: float = 0.5) -> np.ndarray:
    """What a level-mounted camera pitched down pitch_down_rad at LENS_M sees of flat ground (depth along the
    optical axis, 0: nothing), and optionally of a wall box_at_m ahead, box_top_m tall."""
    _, v = np.meshgrid(np.arange(INTR.width_px) + 0.5, np.arange(INTR.height_px) + 0.5)
    y = (v - INTR.cy_px) / INTR.fy_px          # the optical ray's fall per unit depth (level: the row alone)
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    down, ahead = y * c + s, c - y * s          # the ray's fall and its forward run per unit depth
    depth = np.where(down > 1e-6, LENS_M / np.maximum(down, 1e-6), 0.0)
    if box_at_m is not None:                    # a wall across the whole view, box_top_m tall
        hit = box_at_m / np.maximum(ahead, 1e-6)
        height_there = LENS_M - hit * down
        wall = (ahead > 1e-6) & (height_there <= box_top_m) & (height_there >= 0.0)
        depth = np.where(wall & ((depth == 0) | (hit < depth)), hit, depth)
    return np.where((depth > 0.2) & (depth < 10.0), depth, 0.0)


def _tracked(tmp_path: Path, img: np.ndarray, est_z_m: float) -> int:
    cfg: ServiceConfig = load_service_config(None, vehicle="cam", **{
        "log.path": str(tmp_path / "f.jsonl"), "lockstep": True, "goal_m": (0.0, 20.0, 1.0),
        "telemetry.enabled": True,
        "perception.depth": DepthInputConfig(enabled=True, stamp_clock="arrival")})  # type: ignore[arg-type]
    svc, link = camera_service(cfg, INTR)
    q = frames.euler_to_quat(0.0, 0.0, 0.0)     # level, heading north (NED yaw 0), as the estimate says
    for k in range(1, 6):
        link.feed(M.MAVLink_attitude_quaternion_message(k * 20, *q.tolist(), 0, 0, 0))
        svc.view.depth_image(DepthFrame(0.0, "cam", img))
        link.feed(M.MAVLink_local_position_ned_message(k * 20, 0.0, 0.0, -est_z_m, 0.0, 0.0, 0.0))
    return len(svc.view.tracker.obstacles(0.1, est_z_m))


def test_flat_ground_seen_with_height_and_attitude_error_is_not_an_obstacle(tmp_path: Path) -> None:
    # the estimate 0.1 m high and the camera really 1 degree further down than the attitude says
    assert _tracked(tmp_path, _ground(math.radians(1.0)), LENS_M + 0.1) == 0


def test_a_low_wall_ahead_is_still_tracked(tmp_path: Path) -> None:
    assert _tracked(tmp_path, _ground(math.radians(1.0), box_at_m=3.0), LENS_M + 0.1) > 0
