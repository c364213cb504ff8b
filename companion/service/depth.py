"""A depth camera's frames into the tracker: each ROS 2 depth image (companion.core.ros2, from Zenoh) placed with
the vehicle's pose at the image's stamp, deprojected with the latest CameraInfo (companion.perception.depth) and
folded in as a range image's points are (companion.service.dense.fold_points: ground left out, voxel-clustered
3-D obstacles with heights, the DVZ's points). A frame is checked and stored on arrival (store_depth) and folded
in by the tick (fold_depth), as all range input is (companion.service.ranges). The region each placed frame saw
is kept (`seen`, companion.perception.view) for the clearance guard's bound on unseen space, and each frame
folded in is handed to `forward` when it is set (companion.service.forward: the frame to the autopilot as
MAVLink).

Time matching (`[perception.depth] stamp_clock`): a frame's stamp is read on the clock its publisher stamped with,
"system" (the wall clock: ROS 2 drivers stamp with it) or "autopilot" (the autopilot's boot time, as the service
last heard it), and turned into the service's clock; the pose is the one the vehicle reported nearest that time,
from the last POSE_HISTORY states. A frame older than `max_age_s`, stamped in the future (by more than
FUTURE_SLACK_S), from before the oldest pose kept, or without a CameraInfo yet is dropped and counted
(`dropped["depth_image"]`). "arrival" places every frame with the pose on arrival.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from companion.core import frames
from companion.core.camera import Intrinsics
from companion.core.ros2 import DepthFrame
from companion.core.state import FloatArray
from companion.perception.depth import DepthInputConfig, body_points, stride_for
from companion.perception.view import SeenSpace, SeenView
from companion.service.dense import fold_points
from companion.service.inbox import Arrival, DepthTaken, store

if TYPE_CHECKING:
    from companion.service.fusion import VehicleView

POSE_HISTORY = 64            # states kept for matching (1.3 s at 50 Hz)
FUTURE_SLACK_S = 0.05        # a stamp this far ahead of now is clock skew, not a frame from the future


@dataclass
class PoseHistory:
    """The vehicle's last POSE_HISTORY poses (service clock time, position ENU, attitude quaternion), in a ring."""

    t_s: FloatArray = field(default_factory=lambda: np.full(POSE_HISTORY, -math.inf))
    pos_m: FloatArray = field(default_factory=lambda: np.zeros((POSE_HISTORY, 3)))
    quat: FloatArray = field(default_factory=lambda: np.tile([1.0, 0.0, 0.0, 0.0], (POSE_HISTORY, 1)))
    n: int = 0

    def add(self, t_s: float, pos_m: FloatArray, quat: FloatArray) -> None:
        i = self.n % POSE_HISTORY
        self.t_s[i] = t_s
        self.pos_m[i] = pos_m
        self.quat[i] = quat
        self.n += 1

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray] | None:
        """The pose nearest t_s; None when t_s lies before the oldest pose kept (or none is)."""
        if self.n == 0 or t_s < float(np.min(self.t_s)) - 1e-3:
            return None
        i = int(np.argmin(np.abs(self.t_s - t_s)))
        return self.pos_m[i].copy(), self.quat[i].copy()


@dataclass(frozen=True, slots=True)
class DepthFold:
    """A frame as it was folded in: when it was taken (service clock, s), the pose it was placed with, its
    returns within range in the body frame (K, 3; FLU, from the vehicle's centre), the camera's intrinsics, and
    the obstacles it gave the tracker (world: centres (M, 3), radii (M,), half-heights (M,))."""

    t_s: float
    pos_m: FloatArray
    body_to_world: FloatArray
    body_m: FloatArray
    intr: Intrinsics
    centres_m: FloatArray
    radii_m: FloatArray
    half_height_m: FloatArray


@dataclass
class DepthInput:
    """The camera's config, its latest intrinsics (set from Zenoh's thread: one reference, replaced whole) and
    the vehicle's recent poses."""

    cfg: DepthInputConfig
    wall: Callable[[], float] = time.time
    intr: Intrinsics | None = None
    poses: PoseHistory = field(default_factory=PoseHistory)
    seen: SeenSpace = field(init=False)                         # what the recent frames placed saw
    forward: Callable[[DepthFold], None] | None = None          # told of each frame folded in

    def __post_init__(self) -> None:
        self.seen = SeenSpace(self.cfg.seen_memory_s)

    def capture_t(self, v: VehicleView, stamp_s: float) -> float:
        """When a frame stamped stamp_s was taken, on the service's clock."""
        now = v.clock()
        clock = self.cfg.stamp_clock
        if clock == "arrival":
            return now
        ref = self.wall() if clock == "system" else v.sim_ms / 1000.0
        return now - (ref - stamp_s)


def store_depth(v: VehicleView, d: DepthInput, frame: DepthFrame) -> None:
    """On arrival: when the frame was taken, on the service's clock; one too old, from the future or with no
    time is dropped and counted, the rest stored for the tick with the pose then (what "arrival" places it with)."""
    now = v.clock()
    t = d.capture_t(v, frame.stamp_s)
    age = now - t
    if not math.isfinite(t) or age > d.cfg.max_age_s or age < -FUTURE_SLACK_S:
        v.dropped["depth_image"] += 1
        return
    store(v, "depth_image", DepthTaken(frame, t), now)


def fold_depth(v: VehicleView, a: Arrival) -> bool:
    """At the tick: a stored frame placed with the pose nearest when it was taken (or on arrival), deprojected
    and folded into the tracker, its view kept and handed to `forward`; False (counted as dropped) where there is
    no camera info yet, no pose that near, or an image whose size is not its camera info's."""
    d = v.depth
    if d is None:
        return False
    taken = cast(DepthTaken, a.msg)
    frame, t, intr = taken.frame, taken.taken_s, d.intr
    pose = d.poses.at(t) if d.cfg.stamp_clock != "arrival" else (a.pos_m.copy(), a.quat.copy())
    if intr is None or pose is None:
        return False
    body = body_points(d.cfg, frame.depth_m, intr)        # ValueError on a size mismatch: fold_arrived counts it
    pos, quat = pose
    rot = frames.quat_to_matrix(quat)
    c = d.cfg
    h, w = frame.depth_m.shape
    d.seen.add(t, SeenView.of_frame(frame.depth_m, intr, stride_for(c, w, h), pos, rot, c.mount_m,
                                    c.mount_rpy_deg, c.max_range_m))
    centres, radii, half = fold_points(v, pos + body @ rot.T, t, "depth_image", a.peers, pos)
    v.range_t = max(v.range_t, t)
    v.received["depth_image"] += 1
    if d.forward is not None:
        d.forward(DepthFold(t, pos, rot, body, intr, centres, radii, half))
    return True
