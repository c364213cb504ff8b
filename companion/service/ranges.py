"""Range input into the tracker, in two halves: on arrival, each rangefinder message (OBSTACLE_DISTANCE,
DISTANCE_SENSOR, OBSTACLE_DISTANCE_3D) and each Zenoh range image is checked, stamps `range_t` and is stored
with the pose that places it (companion.service.inbox.Arrival); at the tick, `fold_arrived` turns what was
stored into world points, clusters them and folds them into the vehicle view's tracker, oldest first
(companion.service.fusion dispatches the messages; its docstring says how frames, sources and freshness work).

Each stored message is placed with the vehicle's position and attitude when it arrived and stamped with the
service clock's time then, so the tracker a tick sees is the one it would have been with every message folded
in on arrival; a burst's readings still fold in as one frame (inbox.Bursts), in the order they came.

A range image this fresh (RANGE_IMAGE_SUPERSEDES_S) supersedes OBSTACLE_DISTANCE and OBSTACLE_DISTANCE_3D in
the tracker: it sees their points too, with heights. DISTANCE_SENSOR readings (an autopilot's proximity
sectors, a single rangefinder) still count.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from companion.core import frames
from companion.core.messages import DistanceSensor, Message, ObstacleDistance, ObstacleDistance3d
from companion.core.wire import RangeImage
from companion.perception.clusters import cluster, cluster_runs, improved_cones, wall_pieces
from companion.perception.points import (
    DOWN,
    ORIENTATION_FRD,
    UP,
    beyond_range,
    distance_sensor_arc,
    is_horizontal,
    obstacle_3d_point,
    obstacle_3d_usable,
    obstacle_distance_points,
    scan_usable,
)
from companion.perception.sighting import sighting
from companion.service.dense import fold_points
from companion.service.depth import fold_depth
from companion.service.inbox import Arrival, counted, store

if TYPE_CHECKING:
    from companion.service.fusion import VehicleView

log = logging.getLogger("companion")
RANGE_IMAGE_SUPERSEDES_S = 0.5     # a range image this fresh replaces the planar scan in the tracker


# ---- on arrival: check, stamp, store -------------------------------------------------------------------------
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
    t = v.clock()
    v.range_t = t
    store(v, "scan", m, t)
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
    if not nothing and cm < m.min_distance:
        return False                      # nearer than its own minimum: a broken reading
    store(v, "sector", m, t)
    return True


def _obstacle_3d(v: VehicleView, m: ObstacleDistance3d) -> bool:
    if not math.isfinite(v.state_t):
        return _waiting(v, m)
    if not obstacle_3d_usable(m):
        return False
    t = v.clock()
    v.range_t = t
    store(v, "3d", m, t)
    return True


def store_image(v: VehicleView, img: RangeImage, t_s: float | None = None) -> None:
    """A dense range image (Zenoh), seen at t_s (default: now on the service's clock), kept for the tick; one
    whose pose is not finite or whose attitude is no unit quaternion is dropped."""
    if not np.all(np.isfinite(img.pos_m)) or not np.all(np.isfinite(img.quat)) \
            or abs(float(np.linalg.norm(img.quat)) - 1.0) > 0.1:
        v.dropped["range_image"] += 1
        return
    t = v.clock() if t_s is None else t_s
    v.range_t = max(v.range_t, t)
    v.received["range_image"] += 1
    store(v, "range_image", img, t)


# ---- at the tick: points, clusters, the tracker ---------------------------------------------------------------
def fold_arrived(v: VehicleView) -> None:
    """Fold every range message stored since the last tick into the tracker, oldest first, each placed and
    stamped as it arrived; one that cannot be placed is counted in `dropped` under its type."""
    q = v.pending
    while q:
        a = q.popleft()
        fold, mtype = _FOLDS[a.kind]
        counted(v.dropped, mtype, fold, v, a)


def _fold_scan(v: VehicleView, a: Arrival) -> bool:
    m, pos, t = cast(ObstacleDistance, a.msg), a.pos_m, a.t_s
    pts, foot = obstacle_distance_points(m, pos, a.yaw_rad)
    cfg = v.tracker.cfg
    if not pos[2] > cfg.ground_clear_m:   # a level scan's points are all at the vehicle's height
        pts, foot = pts[:0], foot[:0]
    if a.peers is not None and len(pts):
        keep = a.peers.keep(pts)
        pts, foot = pts[keep], foot[keep]
    v.points["scan"] = (pts, t)
    if _image_fresh(v, t):
        return True
    runs = cluster_runs(pts, cfg) if len(pts) else None
    centres, radii = cluster(pts, cfg, pos, foot, runs)
    cones = None if runs is None or not cfg.improved_cone else \
        improved_cones(pts, runs[0], pos, cfg.vehicle_radius_m, runs[1])
    seen = None if runs is None else sighting(pts, runs[0], pos, m.min_distance / 100.0, foot)
    walls = wall_pieces(pts, runs[0], cfg) if runs is not None else None
    v.tracker.update(centres, radii, t, cones=cones, seen=seen, structure=walls)
    return True


def _fold_sector(v: VehicleView, a: Arrival) -> bool:
    """A sector's reading (its arc's points and half-widths; none: nothing seen) in its frame, which is
    folded into the tracker again when that changed what it sees (a frame that never saw an obstacle
    changes nothing there); the GNN's sector points are the frame's, always."""
    m, t, cfg = cast(DistanceSensor, a.msg), a.t_s, v.tracker.cfg
    arc = distance_sensor_arc(m, a.pos_m, a.quat, cfg.gap_m / 2)
    pts, foot = (np.zeros((0, 3)), np.zeros(0)) if arc is None else arc
    b = v.bursts.frame("sector", (m.get_srcSystem(), m.get_srcComponent()), t)
    key = (m.orientation, m.id)
    keep = pts[:, 2] > cfg.ground_clear_m
    if a.peers is not None and len(pts):
        keep &= a.peers.keep(pts)
    if np.count_nonzero(keep) != len(keep):
        pts, foot = pts[keep], foot[keep]
    changed = len(pts) > 0 or b.sees(key)
    b.readings[key] = (pts, foot)
    pts, foot = b.points()
    v.points["sector"] = (pts, t)
    if changed:
        centres, radii = cluster(pts, cfg, a.pos_m, foot)
        v.tracker.update(centres, radii, t, frame=b.ident)
    return True


def _fold_3d(v: VehicleView, a: Arrival) -> bool:
    m, t, cfg = cast(ObstacleDistance3d, a.msg), a.t_s, v.tracker.cfg
    p = obstacle_3d_point(m, a.pos_m, a.quat)
    if p is None:
        return False
    b = v.bursts.frame("3d", (m.get_srcSystem(), m.get_srcComponent()), t)
    key = (int(m.obstacle_id), 0)
    seen = not beyond_range(m, p, a.pos_m) and p[2] > cfg.ground_clear_m    # else nothing seen
    if seen and a.peers is not None:
        seen = bool(a.peers.keep(p[None, :])[0])
    changed = seen or b.sees(key)
    b.readings[key] = (p[None, :], np.zeros(1)) if seen else (np.zeros((0, 3)), np.zeros(0))
    pts, _ = b.points()
    v.points["3d"] = (pts, t)
    if changed and not _image_fresh(v, t):
        r = np.full(len(pts), cfg.min_radius_m)
        v.tracker.update(pts.copy(), r, t, r.copy(), frame=b.ident)     # a 3-D point: as tall as it is wide
    return True


def _fold_image(v: VehicleView, a: Arrival) -> bool:
    """A dense range image: every return as a world point (from the image's own pose), voxel-clustered into
    3-D obstacles."""
    img, t = cast(RangeImage, a.msg), a.t_s
    el_bins, az_bins = img.ranges_m.shape
    el = np.radians(-90.0 + (np.arange(el_bins) + 0.5) * 180.0 / el_bins)[:, None]
    az = np.radians((np.arange(az_bins) + 0.5) * 360.0 / az_bins)[None, :]
    r = img.ranges_m
    ok = np.isfinite(r) & (r > 0)
    # body FLU directions: azimuth clockwise from forward (FRD), elevation up
    d = np.stack([np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)
    pts_body = d[ok] * r[ok][:, None]
    pts = img.pos_m + pts_body @ frames.quat_to_matrix(img.quat).T
    fold_points(v, pts, t, "range_image", a.peers)
    return True


def _image_fresh(v: VehicleView, t_s: float) -> bool:
    """A live 3-D range image at t_s supersedes the scans (OBSTACLE_DISTANCE, _3D) in the tracker: it sees
    their points too, with heights, and their obstacles of unknown height would wall off the passes a 3-D
    planner looks for."""
    img = v.points.get("range_image")
    return img is not None and t_s - img[1] <= RANGE_IMAGE_SUPERSEDES_S


RANGE_HANDLERS: dict[str, Callable[[VehicleView, Any], bool]] = {
    "OBSTACLE_DISTANCE": _obstacle_distance, "DISTANCE_SENSOR": _distance_sensor, "OBSTACLE_DISTANCE_3D": _obstacle_3d,
}
# each stored kind's fold, and the type its failures are counted under in `dropped`
_FOLDS: dict[str, tuple[Callable[[VehicleView, Arrival], bool], str]] = {
    "scan": (_fold_scan, "OBSTACLE_DISTANCE"), "sector": (_fold_sector, "DISTANCE_SENSOR"),
    "3d": (_fold_3d, "OBSTACLE_DISTANCE_3D"), "range_image": (_fold_image, "range_image"),
    "depth_image": (fold_depth, "depth_image"),
}
