"""Rangefinder messages as world-frame (ENU) points.

OBSTACLE_DISTANCE: bin i lies at angle_offset + i * increment (increment_f when set, else the
integer increment), clockwise, from the vehicle's heading in MAV_FRAME_BODY_FRD or from north in
LOCAL_NED / GLOBAL (the message's default frame). 0 and UINT16_MAX are no reading, values below
min_distance are dropped. The scanner is taken as level. DISTANCE_SENSOR: the arc its reading covers
(`distance_sensor_arc`): a proximity sector's reading is the nearest return anywhere in the sector, so at
range d the obstacle lies somewhere on the sector's arc at d, not at its centre bearing; a narrow beam is one
point along its MAV_SENSOR_ORIENTATION. OBSTACLE_DISTANCE_3D: one point in BODY_FRD or LOCAL_NED.

A reading at or beyond the sensor's max_distance is "nothing seen" (a measurement, not an obstacle)
for every message: the MAVLink spec writes max_distance + 1 for it, ArduPilot fills a proximity
sector without a return with max_distance itself. Non-finite input is dropped and counted by the caller.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core import frames
from companion.core.messages import DistanceSensor, ObstacleDistance, ObstacleDistance3d
from companion.core.state import FloatArray

UINT16_MAX = 65535
# bins measured clockwise from the vehicle's heading, or from north
HEADING_FRAMES = (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_LOCAL_FRD)
NORTH_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_LOCAL_NED)
SCAN_FRAMES = frozenset(HEADING_FRAMES + NORTH_FRAMES)
_NO_READING = frozenset({0, UINT16_MAX})   # an OBSTACLE_DISTANCE bin that says nothing
MAX_RANGE_M = 1000.0               # beyond any rangefinder: a larger value is a broken message


def _orientation_frd(name: str) -> tuple[float, float, float] | None:
    """The sensor's axis in body FRD for a MAV_SENSOR_ROTATION_* name: forward rotated by its roll, pitch,
    yaw (roll leaves the axis where it is); None for CUSTOM and names that are not plain rotations."""
    angles = {"ROLL": 0.0, "PITCH": 0.0, "YAW": 0.0}
    words = name.removeprefix("MAV_SENSOR_ROTATION_").split("_")
    if words == ["NONE"]:
        return (1.0, 0.0, 0.0)
    if len(words) % 2 or not all(w in angles and a.isdigit() for w, a in zip(words[::2], words[1::2], strict=True)):
        return None
    for w, a in zip(words[::2], words[1::2], strict=True):
        angles[w] = math.radians(float(a))
    p, y = angles["PITCH"], angles["YAW"]

    def clean(c: float) -> float:
        return 0.0 if abs(c) < 1e-12 else c

    return clean(math.cos(y) * math.cos(p)), clean(math.sin(y) * math.cos(p)), clean(-math.sin(p))


# body FRD unit direction of every MAV_SENSOR_ORIENTATION that names a rotation (all but CUSTOM)
ORIENTATION_FRD: dict[int, tuple[float, float, float]] = {
    k: d for k, e in M.enums["MAV_SENSOR_ORIENTATION"].items()
    if (d := _orientation_frd(e.name)) is not None
}
DOWN = M.MAV_SENSOR_ROTATION_PITCH_270
UP = M.MAV_SENSOR_ROTATION_PITCH_90


def is_horizontal(orientation: int) -> bool:
    """A sensor that looks out sideways (not straight up or down): its readings are obstacles ahead."""
    d = ORIENTATION_FRD.get(orientation)
    return d is not None and abs(d[2]) < 0.9


@functools.lru_cache(maxsize=64)
def _bin_angles(n: int, inc_deg: float, offset_deg: float) -> FloatArray:
    """Clockwise angle (n,) of each bin, radians (a scanner's geometry: the same for every message it sends)."""
    ang: FloatArray = np.radians(offset_deg + np.arange(n) * inc_deg)
    ang.flags.writeable = False
    return ang


def obstacle_distance_points(msg: ObstacleDistance, pos_m: FloatArray, yaw_rad: float) -> tuple[FloatArray, FloatArray]:
    """(K, 3) ENU points of an OBSTACLE_DISTANCE message seen from pos_m with ENU heading yaw_rad, and
    each return's half-width (K,): range x tan(half the bin)."""
    d = np.asarray(msg.distances, dtype=np.float64)
    inc = scan_increment_deg(msg)
    if inc is None:
        return np.zeros((0, 3)), np.zeros(0)
    n = min(len(d), round(360.0 / inc))
    d = d[:n]
    offset = float(msg.angle_offset) if math.isfinite(msg.angle_offset) else 0.0
    lo, hi = msg.min_distance, msg.max_distance
    if lo > 0 and hi <= UINT16_MAX:      # then d > 0 and d != UINT16_MAX follow from lo <= d < hi
        idx = np.flatnonzero((d >= lo) & (d < hi))
    else:
        idx = np.flatnonzero((d > 0) & (d != UINT16_MAX) & (d >= lo) & (d < hi))
    k = len(idx)
    if not k:
        return np.zeros((0, 3)), np.zeros(0)
    ang = _bin_angles(n, inc, offset)[idx]                      # clockwise
    r = d[idx] / 100.0
    # ENU heading of each ray (CCW from east): from the vehicle's heading, or from north
    heading = yaw_rad - ang if msg.frame in HEADING_FRAMES else math.pi / 2 - ang
    pts = np.empty((k, 3))
    pts[:, 0] = pos_m[0] + r * np.cos(heading)
    pts[:, 1] = pos_m[1] + r * np.sin(heading)
    pts[:, 2] = pos_m[2]
    return pts, r * math.tan(math.radians(inc) / 2)


def scan_increment_deg(msg: ObstacleDistance) -> float | None:
    """The bin width of an OBSTACLE_DISTANCE (increment_f before increment), None if it has none."""
    f = float(msg.increment_f)
    inc = f if math.isfinite(f) and f > 0 else float(msg.increment)
    return inc if 0 < inc <= 360 else None


def scan_usable(msg: ObstacleDistance) -> bool:
    """Whether an OBSTACLE_DISTANCE says anything: a known frame, a bin width, min <= max, and at least one
    bin that is a reading (a distance, or max_distance and beyond: nothing seen), not all 'unknown'."""
    if msg.frame not in SCAN_FRAMES or scan_increment_deg(msg) is None or msg.min_distance > msg.max_distance:
        return False
    return any(x not in _NO_READING for x in msg.distances)


PROXIMITY_SECTOR_RAD = math.pi / 4     # a proximity sensor's sector: eight about the vehicle
# MAV_SENSOR_ROTATION_NONE .. YAW_315: the eight horizontal yaws, one per proximity sector (ArduPilot's
# proximity library sends its boundary as one DISTANCE_SENSOR per sector, orientation 0-7)
YAW_SECTORS = frozenset(range(8))
MAX_ARC_POINTS = 64                    # a far arc's points are spread wider, each one wider (its half-width)


def sector_width_rad(msg: DistanceSensor) -> float:
    """The horizontal angle (radians) a DISTANCE_SENSOR reading covers: its horizontal_fov where it gives one;
    else a 45-degree proximity sector for the eight yaw orientations (ArduPilot sends its proximity sectors
    with no field of view: the nearest return within the sector); else 0, a narrow beam. A narrow
    rangefinder that faces one of those yaws says so with its horizontal_fov (a few degrees)."""
    fov = float(getattr(msg, "horizontal_fov", 0.0) or 0.0)
    if math.isfinite(fov) and fov > 0:
        return min(fov, 2 * math.pi)
    return PROXIMITY_SECTOR_RAD if msg.orientation in YAW_SECTORS else 0.0


def distance_sensor_arc(msg: DistanceSensor, pos_m: FloatArray, quat_enu_flu: FloatArray, spacing_m: float,
                        max_points: int = MAX_ARC_POINTS) -> tuple[FloatArray, FloatArray] | None:
    """The ENU points (K, 3) of the arc a DISTANCE_SENSOR reading covers, and each point's half-width (K,);
    None where the reading says nothing (no reading, nothing seen within its range, unknown orientation).

    The arc spans the reading's sector (sector_width_rad) about its axis, turned about the body's vertical
    axis, at the reading's range: its ends lie on the sector's edges, its points at most spacing_m apart
    along it (at most max_points, so a far arc's points are spread wider; their half-widths, half the
    spacing, still join them up). Clustered as a scan is, the arc is the obstacles that reading can be;
    a width of 0 is one point on the axis, of half-width 0."""
    cm = msg.current_distance
    if cm == 0 or cm == UINT16_MAX or cm < msg.min_distance or cm >= msg.max_distance:
        return None
    frd = ORIENTATION_FRD.get(msg.orientation)
    if frd is None:
        return None
    d = cm / 100.0
    width = sector_width_rad(msg)
    n = 1 if width == 0 else int(min(max(math.ceil(width * d / spacing_m) + 1, 2), max_points))
    half = 0.0 if n == 1 else 0.5 * width * d / (n - 1)
    phi = np.linspace(-width / 2, width / 2, n)
    c, s = np.cos(phi), np.sin(phi)
    x, y, z = frd
    # the axis turned by phi about body z (FRD: down), then FRD -> FLU (y and z flip sign)
    body = np.empty((n, 3))
    body[:, 0] = c * x - s * y
    body[:, 1] = -(s * x + c * y)
    body[:, 2] = -z
    pts: FloatArray = pos_m + (body @ frames.quat_to_matrix(quat_enu_flu).T) * d
    return pts, np.full(n, float(half))


def obstacle_3d_usable(msg: ObstacleDistance3d) -> bool:
    """Whether an OBSTACLE_DISTANCE_3D can be placed: finite, in a known frame, and a body-frame point within
    any rangefinder's reach (wherever the vehicle is)."""
    p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    if not np.all(np.isfinite(p)) or msg.frame not in (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_LOCAL_NED):
        return False
    return msg.frame != M.MAV_FRAME_BODY_FRD or float(np.linalg.norm(p)) <= MAX_RANGE_M


def obstacle_3d_point(msg: ObstacleDistance3d, pos_m: FloatArray, quat_enu_flu: FloatArray) -> FloatArray | None:
    """The ENU point of an OBSTACLE_DISTANCE_3D, or None for a broken message (obstacle_3d_usable)."""
    if not obstacle_3d_usable(msg):
        return None
    p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    if msg.frame == M.MAV_FRAME_BODY_FRD:
        out: FloatArray = pos_m + frames.quat_to_matrix(quat_enu_flu) @ frames.frd_to_flu(p)
        return out
    return frames.ned_to_enu(p)


def beyond_range(msg: ObstacleDistance3d, point_m: FloatArray, pos_m: FloatArray) -> bool:
    """Whether an OBSTACLE_DISTANCE_3D point lies at or beyond the message's max_distance from the
    vehicle: nothing seen (a max_distance that is not a positive number says no range is known)."""
    top = float(msg.max_distance)
    return math.isfinite(top) and top > 0 and float(np.linalg.norm(point_m - pos_m)) >= top
