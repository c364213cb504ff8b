"""Range input into the tracker: the rangefinder messages (OBSTACLE_DISTANCE, DISTANCE_SENSOR as a sector's
arc, OBSTACLE_DISTANCE_3D) and the Zenoh range image, each turned into world points, clustered and folded into
the vehicle view's tracker (companion.service.fusion dispatches them; its docstring says how frames, sources
and freshness work).

A range image this fresh (RANGE_IMAGE_SUPERSEDES_S) supersedes OBSTACLE_DISTANCE and OBSTACLE_DISTANCE_3D in
the tracker: it sees their points too, with heights. DISTANCE_SENSOR readings (an autopilot's proximity
sectors, a single rangefinder) still count.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.core import frames
from companion.core.messages import DistanceSensor, Message, ObstacleDistance, ObstacleDistance3d
from companion.core.state import FloatArray
from companion.core.wire import RangeImage
from companion.perception.points import (
    DOWN,
    ORIENTATION_FRD,
    UP,
    beyond_range,
    distance_sensor_arc,
    is_horizontal,
    obstacle_3d_point,
    obstacle_distance_points,
    scan_usable,
)
from companion.perception.tracker import cluster, cluster_runs, improved_cones, sighting, wall_pieces
from companion.perception.voxels import voxel_cluster
from companion.service.inbox import Burst

if TYPE_CHECKING:
    from companion.service.fusion import VehicleView

log = logging.getLogger("companion")
RANGE_IMAGE_SUPERSEDES_S = 0.5     # a range image this fresh replaces the planar scan in the tracker


def _waiting(v: VehicleView, m: Message) -> bool:
    """A range message before the first position: no place yet to put its points. Not bad input (every
    flight starts so); counted in `waiting`, the first of each type said at DEBUG."""
    mtype = m.get_type()
    if not v.waiting[mtype]:
        log.debug("%s before the first position: waiting for it", mtype)
    v.waiting[mtype] += 1
    return True


def _obstacle_distance(v: VehicleView, m: ObstacleDistance) -> bool:
    if not scan_usable(m):                # unknown frame, no bin width, all bins unknown
        return False
    if not math.isfinite(v.state_t):
        return _waiting(v, m)
    pts, foot = obstacle_distance_points(m, v.pos_m, v.yaw_rad)
    cfg = v.tracker.cfg
    if not v.pos_m[2] > cfg.ground_clear_m:     # a level scan's points are all at the vehicle's height
        pts, foot = pts[:0], foot[:0]
    t = v.clock()
    keep = v._off_peers(pts, t)
    if keep is not None:
        pts, foot = pts[keep], foot[keep]
    v.points["scan"] = (pts, t)
    v.range_t = t
    if _image_fresh(v):
        return True
    runs = cluster_runs(pts, cfg) if len(pts) else None
    centres, radii = cluster(pts, cfg, v.pos_m, foot, runs)
    cones = None if runs is None or not cfg.improved_cone else \
        improved_cones(pts, runs[0], v.pos_m, cfg.vehicle_radius_m, runs[1])
    seen = None if runs is None else sighting(pts, runs[0], v.pos_m, m.min_distance / 100.0, foot)
    walls = wall_pieces(pts, runs[0], cfg) if runs is not None else None
    v.tracker.update(centres, radii, t, cones=cones, seen=seen, structure=walls)
    return True


def _distance_sensor(v: VehicleView, m: DistanceSensor) -> bool:
    if m.orientation not in ORIENTATION_FRD or m.min_distance > m.max_distance:
        return False                      # CUSTOM orientation (no axis given) or a broken message
    if not math.isfinite(v.state_t):
        return _waiting(v, m)
    t = v.clock()
    cm = m.current_distance
    no_reading = cm in (0, 65535)
    nothing = no_reading or cm >= m.max_distance          # no reading, or nothing seen within range
    if m.orientation in (DOWN, UP):       # height above ground / clearance overhead: not obstacles ahead
        if nothing:
            return True
        if cm < m.min_distance:
            return False
        if m.orientation == DOWN:
            v.height_agl_m = cm / 100.0
        else:
            v.overhead_m = cm / 100.0
        return True
    if not no_reading and is_horizontal(m.orientation):
        v.range_t = t                     # a sideways sensor that measured (an obstacle, or nothing in range)
    if no_reading:                        # says nothing: an earlier reading of the frame stands
        return True
    cfg = v.tracker.cfg
    arc = distance_sensor_arc(m, v.pos_m, v.quat, cfg.gap_m / 2)
    if arc is None and not nothing:       # nearer than its own minimum: a broken reading
        return False
    pts, foot = (np.zeros((0, 3)), np.zeros(0)) if arc is None else arc
    b = v.bursts.frame("sector", (m.get_srcSystem(), m.get_srcComponent()), t)
    _in_frame(v, b, (m.orientation, m.id), pts, foot, t)
    return True


def _in_frame(v: VehicleView, b: Burst, key: tuple[int, int], pts: FloatArray, foot: FloatArray, t: float) -> None:
    """A sector's reading (its arc's points and half-widths; none: nothing seen) in its frame, which is
    folded into the tracker again when that changed what it sees (a frame that never saw an obstacle
    changes nothing there); the GNN's sector points are the frame's, always."""
    keep = pts[:, 2] > v.tracker.cfg.ground_clear_m
    off = v._off_peers(pts, t)
    if off is not None:
        keep &= off
    if np.count_nonzero(keep) != len(keep):
        pts, foot = pts[keep], foot[keep]
    changed = len(pts) > 0 or b.sees(key)
    b.readings[key] = (pts, foot)
    pts, foot = b.points()
    v.points["sector"] = (pts, t)
    if changed:
        centres, radii = cluster(pts, v.tracker.cfg, v.pos_m, foot)
        v.tracker.update(centres, radii, t, frame=b.ident)


def _obstacle_3d(v: VehicleView, m: ObstacleDistance3d) -> bool:
    if not math.isfinite(v.state_t):
        return _waiting(v, m)
    p = obstacle_3d_point(m, v.pos_m, v.quat)
    if p is None:
        return False
    t = v.clock()
    v.range_t = t
    b = v.bursts.frame("3d", (m.get_srcSystem(), m.get_srcComponent()), t)
    key = (int(m.obstacle_id), 0)
    seen = not beyond_range(m, p, v.pos_m) and p[2] > v.tracker.cfg.ground_clear_m    # else nothing seen
    if seen:
        keep = v._off_peers(p[None, :], t)
        seen = keep is None or bool(keep[0])
    changed = seen or b.sees(key)
    b.readings[key] = (p[None, :], np.zeros(1)) if seen else (np.zeros((0, 3)), np.zeros(0))
    pts, _ = b.points()
    v.points["3d"] = (pts, t)
    if changed and not _image_fresh(v):
        r = np.full(len(pts), v.tracker.cfg.min_radius_m)
        v.tracker.update(pts.copy(), r, t, r.copy(), frame=b.ident)     # a 3-D point: as tall as it is wide
    return True


def _image_fresh(v: VehicleView) -> bool:
    """A live 3-D range image supersedes the scans (OBSTACLE_DISTANCE, _3D) in the tracker: it sees their
    points too, with heights, and their obstacles of unknown height would wall off the passes a 3-D planner
    looks for."""
    img = v.points.get("range_image")
    return img is not None and v.clock() - img[1] <= RANGE_IMAGE_SUPERSEDES_S


def fold_image(v: VehicleView, img: RangeImage, t_s: float | None = None) -> None:
    """A dense range image (Zenoh): every return as a world point, voxel-clustered into 3-D obstacles,
    seen at t_s (default: now on the service's clock)."""
    el_bins, az_bins = img.ranges_m.shape
    el = np.radians(-90.0 + (np.arange(el_bins) + 0.5) * 180.0 / el_bins)[:, None]
    az = np.radians((np.arange(az_bins) + 0.5) * 360.0 / az_bins)[None, :]
    r = img.ranges_m
    ok = np.isfinite(r) & (r > 0)
    if not np.all(np.isfinite(img.pos_m)) or not np.all(np.isfinite(img.quat)) \
            or abs(float(np.linalg.norm(img.quat)) - 1.0) > 0.1:
        v.dropped["range_image"] += 1
        return
    # body FLU directions: azimuth clockwise from forward (FRD), elevation up
    d = np.stack([np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)
    pts_body = d[ok] * r[ok][:, None]
    pts = img.pos_m + pts_body @ frames.quat_to_matrix(img.quat).T
    fold_points(v, pts, v.clock() if t_s is None else t_s, "range_image")


def fold_points(v: VehicleView, pts: FloatArray, t: float, source: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A dense 3-D frame's world points (a range image's, a depth camera's), seen at t: the ground's left out
    (at or below ground_clear_m), the rest voxel-clustered into 3-D obstacles with heights and folded into the
    tracker; kept as the source's latest points (the GNN's) and counted in `received[source]`. Returns the
    obstacles folded in: centres (M, 3), radii (M,), half-heights (M,)."""
    pts = pts[pts[:, 2] > v.tracker.cfg.ground_clear_m]
    keep = v._off_peers(pts, t)
    if keep is not None:
        pts = pts[keep]
    centres, radii, half = voxel_cluster(pts, v.tracker.cfg.gap_m, v.tracker.cfg.max_width_m)
    v.points[source] = (pts, t)
    v.tracker.update(centres, radii, t, half)
    v.range_t = max(v.range_t, t)
    v.received[source] += 1
    return centres, radii, half


RANGE_HANDLERS: dict[str, Callable[[VehicleView, Any], bool]] = {
    "OBSTACLE_DISTANCE": _obstacle_distance, "DISTANCE_SENSOR": _distance_sensor, "OBSTACLE_DISTANCE_3D": _obstacle_3d,
}
