"""Dense 3-D frames into the tracker: a range image's or a depth camera's world points, the ground left out, the
rest voxel-clustered into 3-D obstacles with heights (companion.perception.voxels). Both the range-image fold
(companion.service.ranges) and the depth camera's (companion.service.depth) end here, at the tick."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from companion.core.state import FloatArray
from companion.perception.voxels import voxel_cluster

if TYPE_CHECKING:
    from companion.service.fusion import VehicleView
    from companion.service.inbox import PeerMask


def fold_points(v: VehicleView, pts: FloatArray, t: float, source: str, peers: PeerMask | None = None,
                origin_m: FloatArray | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
    """World points (K, 3) seen at t into the tracker: those at or below ground_clear_m (a depth camera's, seen
    from origin_m: plus ground_rise_per_m for each metre they lie from it horizontally) are ground; those on a
    fleet's peer (peers, as they were when the frame arrived) are the peer's; the rest are clustered, folded in
    and kept as the source's latest points (the GNN's). Returns the obstacles folded in: centres (M, 3), radii
    (M,), half-heights (M,)."""
    cfg = v.tracker.cfg
    clear: float | FloatArray = cfg.ground_clear_m
    if origin_m is not None and cfg.ground_rise_per_m > 0 and len(pts):
        clear = clear + cfg.ground_rise_per_m * np.hypot(pts[:, 0] - origin_m[0], pts[:, 1] - origin_m[1])
    pts = pts[pts[:, 2] > clear]
    if peers is not None and len(pts):
        pts = pts[peers.keep(pts)]
    centres, radii, half = voxel_cluster(pts, cfg.gap_m, cfg.max_width_m)
    v.points[source] = (pts, t)
    v.tracker.update(centres, radii, t, half)
    return centres, radii, half
