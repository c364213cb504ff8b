"""The per-message and per-tick shortcuts compute exactly what the plain numpy forms did, to the bit: SITL flights
and `companion replay` depend on it (issue 17)."""

from __future__ import annotations

import itertools

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core.frames import norm_xyz
from companion.perception.clusters import cluster, cluster_runs, improved_cones
from companion.perception.points import obstacle_distance_points
from companion.perception.tracker import Tracker, TrackerConfig
from companion.service.decision import _distance


def _runs_reference(points: np.ndarray, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """cluster_runs as first written (np.linalg.norm, the group start by index)."""
    k = len(points)
    step = np.zeros(k)
    step[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1)
    new_group = step > cfg.gap_m
    along = np.cumsum(np.where(new_group, 0.0, step))
    group_start = np.maximum.accumulate(np.where(new_group | (np.arange(k) == 0), np.arange(k), 0))
    piece = np.floor((along - along[group_start]) / cfg.max_width_m)
    boundary = np.ones(k, dtype=bool)
    boundary[1:] = new_group[1:] | (piece[1:] != piece[:-1])
    return np.flatnonzero(boundary), np.cumsum(boundary) - 1


def test_norms_are_np_linalg_norm_to_the_bit() -> None:
    """The cruise governor's and the escape's |v| in floats (frames.norm_xyz) and the failsafes' distance are
    np.linalg.norm's."""
    rng = np.random.default_rng(3)
    v = rng.normal(size=(5000, 3)) * rng.uniform(1e-3, 1e3, size=(5000, 1))
    for a, b in itertools.pairwise(v):
        x, y, z = a.tolist()
        assert norm_xyz(x, y, z) == float(np.linalg.norm(a))
        assert norm_xyz(x, y, 0.0) == float(np.linalg.norm(np.array([x, y, 0.0])))   # planar
        assert _distance(a, b) == float(np.linalg.norm(a - b))


def test_cluster_runs_match_the_reference_on_scans_with_walls_gaps_and_repeats() -> None:
    rng = np.random.default_rng(4)
    cfg = TrackerConfig()
    for _ in range(300):
        k = int(rng.integers(1, 80))
        steps = rng.choice([0.0, 0.05, 0.2, 0.31, 1.5], size=(k, 1)) * rng.normal(size=(k, 3))
        pts = np.cumsum(steps, axis=0)
        starts, owner = cluster_runs(pts, cfg)
        ref_starts, ref_owner = _runs_reference(pts, cfg)
        assert starts.tobytes() == ref_starts.tobytes() and owner.tobytes() == ref_owner.tobytes()
        origin = rng.normal(size=3)
        foot = rng.uniform(0, 0.1, k)
        c, r = cluster(pts, cfg, origin, foot)
        c2, r2 = cluster(pts, cfg, origin, foot, (starts, owner))
        assert c.tobytes() == c2.tobytes() and r.tobytes() == r2.tobytes() and len(c) == len(starts)
        ax, half = improved_cones(pts, starts, origin, 0.2)
        ax2, half2 = improved_cones(pts, starts, origin, 0.2, owner)
        assert ax.tobytes() == ax2.tobytes() and half.tobytes() == half2.tobytes()


def test_scan_bins_outside_min_and_max_are_dropped_in_both_mask_forms() -> None:
    d = [0, 5, 10, 11, 3999, 4000, 4001, 65534, 65535] * 8
    for lo, hi in ((10, 4000), (0, 4000), (10, 65535), (0, 65535)):
        msg = M.MAVLink_obstacle_distance_message(0, 0, d, 5, lo, hi, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)
        pts, foot = obstacle_distance_points(msg, np.array([1.0, 2.0, 1.0]), 0.3)
        a = np.asarray(d, dtype=np.float64)
        want = (a > 0) & (a != 65535) & (a >= lo) & (a < hi)
        assert len(pts) == len(foot) == int(want.sum())
        ang = np.radians(np.arange(72)[want] * 5.0)
        r = a[want] / 100.0
        assert pts[:, 0].tobytes() == (1.0 + r * np.cos(0.3 - ang)).tobytes()
        assert pts[:, 1].tobytes() == (2.0 + r * np.sin(0.3 - ang)).tobytes()


def test_tracker_cones_fall_back_to_circles_for_tracks_a_scan_did_not_refresh() -> None:
    tr = Tracker(TrackerConfig(improved_cone=True))
    c = np.array([[0.0, 2.0, 1.0], [2.0, 0.0, 1.0]])
    tr.update(c, np.array([0.2, 0.2]), 0.0, cones=(np.array([1.0, 2.0]), np.array([0.1, 0.2])))
    tr.update(c[:1], np.array([0.2]), 0.1, cones=(np.array([1.5]), np.array([0.15])))
    assert tr.cone_axis[0] == 1.5 and np.isnan(tr.cone_axis[1]) and np.isnan(tr.cone_half[1])
    tr.update(c, np.array([0.2, 0.2]), 0.2)                     # a source without cones: every cone goes
    assert np.isnan(tr.cone_axis).all() and len(tr.pos) == 2
    obs = tr.obstacles(0.2, 1.0)
    assert obs.cone_axis_rad is not None and np.isnan(obs.cone_axis_rad).all()
