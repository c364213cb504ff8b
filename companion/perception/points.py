"""Rangefinder messages as world-frame (ENU) points.

OBSTACLE_DISTANCE: bin i lies at angle_offset + i * increment (increment_f when set, else the
integer increment), clockwise, from the vehicle's heading in MAV_FRAME_BODY_FRD or from north in
LOCAL_NED / GLOBAL (the message's default frame). 0 and UINT16_MAX are no reading, max_distance + 1
is "nothing within range", values below min_distance are dropped. The scanner is taken as level.
DISTANCE_SENSOR: one point along its MAV_SENSOR_ORIENTATION. OBSTACLE_DISTANCE_3D: one point in
BODY_FRD or LOCAL_NED. Non-finite input is dropped and counted by the caller.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion import frames
from companion.state import FloatArray

UINT16_MAX = 65535
_BODY_FRAMES = (M.MAV_FRAME_BODY_FRD,)
# body FRD unit direction of each MAV_SENSOR_ORIENTATION the service understands
ORIENTATION_FRD: dict[int, tuple[float, float, float]] = {
    **{k: (math.cos(math.radians(45 * k)), math.sin(math.radians(45 * k)), 0.0) for k in range(8)},
    M.MAV_SENSOR_ROTATION_PITCH_90: (0.0, 0.0, -1.0),     # up
    M.MAV_SENSOR_ROTATION_PITCH_270: (0.0, 0.0, 1.0),     # down
}


def obstacle_distance_points(msg: Any, pos_m: FloatArray, yaw_rad: float) -> tuple[FloatArray, FloatArray]:
    """(K, 3) ENU points of an OBSTACLE_DISTANCE message seen from pos_m with ENU heading yaw_rad, and
    each return's half-width (K,): range x tan(half the bin)."""
    d = np.asarray(msg.distances, dtype=np.float64)
    inc = float(msg.increment_f) if math.isfinite(msg.increment_f) and msg.increment_f > 0 else float(msg.increment)
    if inc <= 0:
        return np.zeros((0, 3)), np.zeros(0)
    n = min(len(d), round(360.0 / inc))
    d = d[:n]
    offset = float(msg.angle_offset) if math.isfinite(msg.angle_offset) else 0.0
    valid = (d > 0) & (d != UINT16_MAX) & (d >= msg.min_distance) & (d <= msg.max_distance)
    if not valid.any():
        return np.zeros((0, 3)), np.zeros(0)
    ang = np.radians(offset + np.arange(n)[valid] * inc)       # clockwise
    r = d[valid] / 100.0
    # ENU heading of each ray (CCW from east): from the vehicle's heading, or from north
    heading = yaw_rad - ang if msg.frame in _BODY_FRAMES else math.pi / 2 - ang
    pts = np.column_stack([pos_m[0] + r * np.cos(heading), pos_m[1] + r * np.sin(heading),
                           np.full(len(r), pos_m[2])])
    return pts, r * math.tan(math.radians(inc) / 2)


def distance_sensor_point(msg: Any, pos_m: FloatArray, quat_enu_flu: FloatArray) -> FloatArray | None:
    """The ENU point a DISTANCE_SENSOR reading names, or None (no reading, unknown orientation)."""
    cm = msg.current_distance
    if cm == 0 or cm == UINT16_MAX or cm < msg.min_distance or cm > msg.max_distance:
        return None
    frd = ORIENTATION_FRD.get(msg.orientation)
    if frd is None:
        return None
    body = frames.frd_to_flu(np.array(frd))
    out: FloatArray = pos_m + frames.quat_to_matrix(quat_enu_flu) @ body * (cm / 100.0)
    return out


def obstacle_3d_point(msg: Any, pos_m: FloatArray, quat_enu_flu: FloatArray) -> FloatArray | None:
    p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    if not np.all(np.isfinite(p)):
        return None
    if msg.frame == M.MAV_FRAME_BODY_FRD:
        out: FloatArray = pos_m + frames.quat_to_matrix(quat_enu_flu) @ frames.frd_to_flu(p)
        return out
    return frames.ned_to_enu(p)
