"""Points -> obstacles: one ordered scan's points clustered into circles with radii (centres set behind the
visible surface), the pieces cut from a wall, and Alsaab and Bicker's improved cone per cluster.

Points taken in scan order are split where successive points are more than `gap_m` apart, and long clusters
(walls) are cut into pieces no wider than `max_width_m`, so each obstacle is a compact circle as the
collision cone assumes. Vectorised over the runs of one scan.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray
from companion.perception.tracker import TrackerConfig

Runs = tuple[NDArray[np.intp], NDArray[np.intp]]


def cluster_runs(points: FloatArray, cfg: TrackerConfig) -> Runs:
    """(starts, owner): the first index of each cluster's contiguous run, and each point's cluster."""
    k = len(points)
    d = points[1:] - points[:-1]
    step = np.zeros(k)
    step[1:] = np.sqrt(np.add.reduce(d * d, axis=1))          # |p_i - p_(i-1)|, as np.linalg.norm sums it
    new_group = step > cfg.gap_m
    along = np.where(new_group, 0.0, step).cumsum()
    # `along` at each point's group start: it never decreases, so the running maximum over the starts
    base = np.maximum.accumulate(np.where(new_group, along, 0.0))
    piece = np.floor((along - base) / cfg.max_width_m)
    boundary = np.ones(k, dtype=bool)
    boundary[1:] = new_group[1:] | (piece[1:] != piece[:-1])
    owner: NDArray[np.intp] = boundary.cumsum() - 1
    return boundary.nonzero()[0], owner


def wall_pieces(points: FloatArray, starts: NDArray[np.intp], cfg: TrackerConfig) -> NDArray[np.bool_]:
    """Which clusters (M,) of cluster_runs' `starts` are pieces cut from a longer run (a wall): where such a
    piece lies along the wall is where the cut fell, which moves with the view, so it measures no velocity
    (Tracker.update's `structure`)."""
    if not len(starts):
        return np.zeros(0, dtype=bool)
    d = points[1:] - points[:-1]
    new_group = np.zeros(len(points), dtype=bool)
    new_group[1:] = np.sqrt(np.add.reduce(d * d, axis=1)) > cfg.gap_m
    group = new_group.cumsum()[starts]                 # the run each cluster was cut from
    out: NDArray[np.bool_] = np.bincount(group)[group] > 1
    return out


def improved_cones(points: FloatArray, starts: NDArray[np.intp], origin: FloatArray, grow_m: float,
                   owner: NDArray[np.intp] | None = None) -> tuple[FloatArray, FloatArray]:
    """Alsaab and Bicker's cone per cluster (thesis, "Addition of Collision Cone"): every point grown by
    the vehicle radius, the outermost left and right tangents seen from origin. Returns the cone's
    axis angle and half-angle per cluster (ENU, radians). Vectorised with reduceat over the runs;
    owner (K,), each point's run, as cluster_runs gives it (found from starts when not given)."""
    rel = points[:, :2] - origin[:2]
    d = np.hypot(rel[:, 0], rel[:, 1])
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    # unwrap each run around its first point so that left/right compare across +-pi
    if owner is None:
        owner = np.cumsum(np.isin(np.arange(len(points)), starts)) - 1
    ref = phi[starts][owner]
    phi = ref + np.remainder(phi - ref + np.pi, 2 * np.pi) - np.pi
    half = np.arcsin(np.minimum(grow_m / np.maximum(d, 1e-9), 1.0))
    left = np.maximum.reduceat(phi + half, starts)
    right = np.minimum.reduceat(phi - half, starts)
    return 0.5 * (left + right), 0.5 * (left - right)


def _reach(points: FloatArray, centre: FloatArray, owner: NDArray[np.intp], foot: FloatArray | None) -> FloatArray:
    """Each point's distance (K,) from its cluster's centre, plus its footprint (np.linalg.norm's sum)."""
    rel = points - centre[owner]
    reach: FloatArray = np.sqrt(np.add.reduce(rel * rel, axis=1))
    return reach if foot is None else reach + foot


def cluster(points: FloatArray, cfg: TrackerConfig, origin: FloatArray | None = None,
            footprint_m: FloatArray | None = None, runs: Runs | None = None) -> tuple[FloatArray, FloatArray]:
    """Centres (M, 3) and radii (M,) of the obstacles in one ordered scan of points (K, 3). Vectorised.

    Successive points more than gap_m apart start a new obstacle, and a long run (a wall) is cut
    every max_width_m of its length, so each obstacle is a compact circle as the cone assumes.
    A sensor sees only an obstacle's near side: with the sensor's origin given, each centre is set
    one radius (at most half max_width_m) behind the visible surface, and the radius grown so that the
    circle still holds every point. footprint_m (K,) is each
    return's half-width (range x tan(half a bin)): a far obstacle hit by one beam is that wide.
    runs: cluster_runs(points, cfg), where the caller has it already.
    """
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    starts, owner = cluster_runs(points, cfg) if runs is None else runs
    centre = 0.5 * (np.minimum.reduceat(points, starts, axis=0) + np.maximum.reduceat(points, starts, axis=0))
    radius = np.maximum(np.maximum.reduceat(_reach(points, centre, owner, footprint_m), starts), cfg.min_radius_m)
    if origin is not None:
        away = centre[:, :2] - origin[:2]
        n = np.hypot(away[:, 0], away[:, 1])
        ok = n > 1e-6
        push = np.minimum(radius, cfg.max_width_m / 2)
        if np.count_nonzero(ok) == len(ok):
            centre[:, :2] += away * (push / n)[:, None]
        else:
            centre[ok, :2] += away[ok] * (push[ok] / n[ok])[:, None]
        # the circle must still hold every point seen: a flat piece (a wall) whose circle only touched the
        # surface at its middle would leave a notch as deep as the push where two pieces meet
        radius = np.maximum(np.maximum.reduceat(_reach(points, centre, owner, footprint_m), starts),
                            cfg.min_radius_m)
    return centre, radius
