"""Depth images into body-frame points: the `[perception.depth]` config and the deprojection.

A depth image (any ROS 2 depth driver's sensor_msgs/msg/Image, 16UC1 in mm or 32FC1 in m) is deprojected with
its CameraInfo's K (companion.core.camera) into the camera's optical frame, turned into the body frame (FLU)
by the configured mount, and decimated first: every `stride`-th pixel in each direction, the stride the
smallest (at least `decimation`) that leaves at most `max_pixels` pixels, so a frame costs the same whatever
resolution the driver sends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core import ros2
from companion.core.camera import Intrinsics, deproject, optical_to_body
from companion.core.fields import Checked, Rule, bounded, checked, one_of, vector
from companion.core.state import FloatArray

# how an image's header.stamp is read: the publisher's wall clock (ROS 2 drivers stamp with it), the
# autopilot's boot time (a simulator stamping with its own clock), or not at all (the pose on arrival)
STAMP_CLOCKS = ("system", "autopilot", "arrival")


@dataclass(frozen=True, slots=True)
class DepthInputConfig(Checked):
    """[perception.depth]: a depth camera's ROS 2 topics on Zenoh (rmw_zenoh's keys), its mount in the body
    frame (FLU, m; roll, pitch, yaw in degrees as companion.core.camera says), and how its frames are placed."""

    WHERE = "perception.depth"
    RULES = (
        Rule("min_range_m", lambda c: c.min_range_m < c.max_range_m, "must be below max_range_m={max_range_m!r}"),
        Rule("forward_to_autopilot", lambda c: c.enabled or not c.forward_to_autopilot,
             "needs enabled = true as well (no camera, nothing to forward)"),
    )

    enabled: bool = False
    domain_id: int = bounded(0, 0, ros2.MAX_DOMAIN_ID)
    image_topic: str = checked("/camera/camera/depth/image_rect_raw", problem=ros2.check_topic)
    info_topic: str = checked("/camera/camera/depth/camera_info", problem=ros2.check_topic)
    mount_m: tuple[float, float, float] = vector((0.1, 0.0, 0.0), 3, -360, 360, unit="m")
    mount_rpy_deg: tuple[float, float, float] = vector((0.0, 0.0, 0.0), 3, -360, 360, unit="deg")
    stamp_clock: str = one_of("system", STAMP_CLOCKS)
    # a frame older than this (its stamp against the clock it is read on) is dropped, not placed
    max_age_s: float = bounded(0.3, 0, 5, unit="s", lo_open=True)
    decimation: int = bounded(1, 1, 64)              # the least stride
    max_pixels: int = bounded(8000, 100, 1_000_000)  # a frame's pixels after the stride, at most
    min_range_m: float = bounded(0.2, 0, 100, unit="m")
    max_range_m: float = bounded(10.0, 0, 100, unit="m", lo_open=True)
    # the view is limited: the guard bounds the speed into space the recent frames did not see (perception.view)
    limit_unseen: bool = True
    # ... what the frames of this long saw together (companion.perception.view.SeenSpace); 0: the last frame's
    seen_memory_s: float = bounded(1.0, 0, 10, unit="s")
    # the heading setpoint turns toward the planner's direction, at most at the airframe's yaw rate
    yaw_to_look: bool = True
    # each frame folded in also goes to the autopilot: OBSTACLE_DISTANCE and OBSTACLE_DISTANCE_3D
    # (companion.service.forward), for its own collision prevention
    forward_to_autopilot: bool = False


def stride_for(cfg: DepthInputConfig, width_px: int, height_px: int) -> int:
    """The least stride, at least cfg.decimation, that leaves at most cfg.max_pixels of the image."""
    s = max(cfg.decimation, math.ceil(math.sqrt(width_px * height_px / cfg.max_pixels)))
    while math.ceil(width_px / s) * math.ceil(height_px / s) > cfg.max_pixels:
        s += 1
    return s


def body_points(cfg: DepthInputConfig, depth_m: FloatArray, intr: Intrinsics) -> FloatArray:
    """The image's returns within range as body-frame points (K, 3), FLU, from the vehicle's centre."""
    h, w = depth_m.shape
    if (w, h) != (intr.width_px, intr.height_px):
        raise ValueError(f"depth image is {w} x {h}, its camera info {intr.width_px} x {intr.height_px}")
    pts = deproject(depth_m, intr, stride_for(cfg, w, h), cfg.min_range_m, cfg.max_range_m)
    out: FloatArray = pts @ optical_to_body(cfg.mount_rpy_deg).T + np.asarray(cfg.mount_m)
    return out
