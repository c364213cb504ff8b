"""An obstacle seen only in part (from near, or reaching inside the scan's minimum range) keeps the largest
credible extent it had instead of shrinking to the sliver it shows; one seen whole updates as it is seen, and
only a view with enough beams on it sets that extent (one or two beams show their own footprint)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.mavlink.fake import FakeLink
from companion.perception.sighting import Sighting
from companion.perception.tracker import EXTENT_HOLD_S, Tracker, TrackerConfig
from companion.service.fusion import VehicleView

ORIGIN = np.zeros(3)


def _seen(beams: list[int], near_m: list[float], blind_m: float = 0.2, foot_m: float = 0.0) -> Sighting:
    return Sighting(ORIGIN, blind_m, np.array(beams, dtype=np.intp), np.array(near_m), np.full(len(beams), foot_m))


def _whole_pole(tr: Tracker, t_s: float, r: float = 0.4) -> None:
    """The pole at (0, 3.4) seen whole from the origin: eight beams, its surface 3 m away."""
    tr.update(np.array([[0.0, 3.0 + r, 1.0]]), np.array([r]), t_s, seen=_seen([8], [3.0]))


def test_a_partial_view_keeps_the_credible_extent_where_the_track_is() -> None:
    tr = Tracker(TrackerConfig())
    for k in range(3):
        _whole_pole(tr, 0.05 * k)
    assert tr.radius[0] == pytest.approx(0.4) and tr.extent[0] == pytest.approx(0.4)
    # from near (its surface within two radii): a 0.09 m sliver
    tr.update(np.array([[-0.05, 3.3, 1.0]]), np.array([0.09]), 0.15, seen=_seen([2], [0.6]))
    assert len(tr.pos) == 1 and tr.pos[0, :2] == pytest.approx([0.0, 3.4])   # where the whole views put it
    hold = EXTENT_HOLD_S
    faded = 0.09 + (0.4 - 0.09) * np.exp(-0.05 / hold)
    holds = np.hypot(-0.05, 3.3 - 3.4) + 0.09            # the circle that holds the sliver's too
    assert tr.radius[0] == pytest.approx(max(faded, holds))
    assert tr.extent[0] == pytest.approx(0.4) and np.all(tr.vel == 0.0)       # a partial view measures nothing
    for k in range(1, 40):                                                    # 2 s more of slivers: it fades
        tr.update(np.array([[-0.05, 3.3, 1.0]]), np.array([0.09]), 0.15 + 0.05 * k, seen=_seen([2], [0.6]))
    assert tr.radius[0] == pytest.approx(0.09 + (0.4 - 0.09) * np.exp(-2.0 / hold)) and tr.radius[0] > holds
    assert tr.pos[0, :2] == pytest.approx([0.0, 3.4])
    for k in range(40, 200):                             # 8 s more: down to what holds the sliver
        tr.update(np.array([[-0.05, 3.3, 1.0]]), np.array([0.09]), 0.15 + 0.05 * k, seen=_seen([2], [0.6]))
    assert tr.radius[0] == pytest.approx(holds)


def test_inside_the_minimum_range_is_partial_and_far_views_update_as_seen() -> None:
    tr = Tracker(TrackerConfig())
    _whole_pole(tr, 0.0)
    # many beams, far from the surface, but within twice the extent of the 1 m blind range: partial
    tr.update(np.array([[0.0, 3.2, 1.0]]), np.array([0.2]), 0.1, seen=_seen([9], [1.7], blind_m=1.0))
    assert tr.radius[0] > 0.39 and tr.pos[0, 1] == pytest.approx(3.4)
    tr.update(np.array([[0.0, 3.25, 1.0]]), np.array([0.25]), 0.2, seen=_seen([6], [3.0]))    # whole: smaller
    assert tr.radius[0] == 0.25 and tr.extent[0] == 0.25 and tr.pos[0, 1] == 3.25
    tr.update(np.array([[0.0, 3.4, 1.0]]), np.array([0.45]), 0.3, seen=_seen([2], [3.0]))     # two beams, far:
    assert tr.radius[0] == 0.45 and tr.extent[0] == 0.25                     # as seen, but no measure of extent
    tr.update(np.array([[0.0, 3.3, 1.0]]), np.array([0.3]), 0.4)             # no Sighting: as seen
    assert tr.radius[0] == 0.3 and tr.extent[0] == 0.3


def test_a_partial_view_off_the_track_gets_the_extent_behind_it() -> None:
    """Within the gate but clear of the track's circle: the view is given the extent behind its returns (the
    space in front of them was seen empty), its centre moved back from the sensor by the radius it gained."""
    tr = Tracker(TrackerConfig())
    _whole_pole(tr, 0.0, r=0.2)
    near = Sighting(np.array([0.0, 2.4, 1.0]), 0.2, np.array([1], dtype=np.intp), np.array([0.3]), np.zeros(1))
    tr.update(np.array([[0.0, 2.75, 1.0]]), np.array([0.05]), 0.05, seen=near)
    held = 0.05 + (0.2 - 0.05) * np.exp(-0.05 / EXTENT_HOLD_S)
    assert tr.radius[0] == pytest.approx(held)
    assert tr.pos[0, :2] == pytest.approx([0.0, 2.75 + held - 0.05])


def test_the_credible_extent_is_the_whole_views_radius_less_its_beams_footprint() -> None:
    """From afar each return is range x tan(half a bin) wide, and a cluster's radius holds that: no part of
    the obstacle, so not kept when near views (narrow beams) see it smaller. A 1 m gap stays 1 m."""
    tr = Tracker(TrackerConfig())
    tr.update(np.array([[0.0, 3.4, 1.0]]), np.array([0.4]), 0.0, seen=_seen([8], [3.0], foot_m=0.13))
    assert tr.radius[0] == 0.4 and tr.extent[0] == pytest.approx(0.27)
    tr.update(np.array([[0.0, 3.4, 1.0]]), np.array([0.2]), 0.05, seen=_seen([8], [0.4], foot_m=0.02))
    assert tr.radius[0] == pytest.approx(0.2 + 0.07 * np.exp(-0.05 / EXTENT_HOLD_S))


def test_a_track_only_ever_under_one_beam_has_no_credible_extent_to_keep() -> None:
    tr = Tracker(TrackerConfig())
    tr.update(np.array([[0.0, 3.2, 1.0]]), np.array([0.44]), 0.0, seen=_seen([1], [3.0]))    # one beam's width
    assert tr.extent[0] == 0.0
    tr.update(np.array([[0.0, 3.05, 1.0]]), np.array([0.05]), 0.1, seen=_seen([2], [0.2], blind_m=0.1))
    assert tr.radius[0] == 0.05                          # a footprint is an upper bound, not an extent


def _scan_cm(pos: np.ndarray, centre: np.ndarray, r: float, max_cm: int) -> list[int]:
    """A 72-bin body-FRD scan of a circle from pos (the vehicle facing north), in cm; nothing: max + 1."""
    ang = np.radians(np.arange(72) * 5.0)
    u = np.stack([np.sin(ang), np.cos(ang)], axis=1)
    rel = centre - pos
    b = u @ rel
    disc = b * b - (rel @ rel - r * r)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t > 0)
    return [int(x) for x in np.where(hit, np.round(t * 100), max_cm + 1)]


def test_closing_in_on_a_pole_in_a_scan_it_keeps_its_extent_and_its_front() -> None:
    """PX4's OBSTACLE_DISTANCE at 20 Hz, 5-degree bins, 0.3 m minimum range, the vehicle closing on a
    0.4 m pole at 1 m/s until its surface is 0.15 m away (inside the minimum range), then hovering. The
    tracked radius fell to 0.06 m and no obstacle covered the pole's centre nor reached its front (the
    nearest edge 0.14 m behind the surface); now the obstacles on the pole keep about its extent and cover
    its centre. Its front, inside the minimum range, is between the two pieces a near view cuts the pole
    into, each kept where it was last seen whole: their circles still reach nearer than before."""
    clock = [0.0]
    v = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: clock[0])
    link = FakeLink()
    link.start(v.handle)
    link.feed(M.MAVLink_attitude_quaternion_message(0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0))     # facing north
    centre, r = np.array([0.0, 6.0]), 0.4
    smallest, behind = np.inf, -np.inf
    for k in range(120):
        north = min(0.05 * k, 6.0 - r - 0.15)
        ms = 50 * (k + 1)
        clock[0] = ms / 1000
        link.feed(M.MAVLink_local_position_ned_message(ms, north, 0.0, -1.0, 1.0, 0.0, 0.0))
        link.feed(M.MAVLink_obstacle_distance_message(ms * 1000, 0, _scan_cm(np.array([0.0, north]), centre, r,
                                                                             4000), 5, 30, 4000, 5.0, 0.0,
                                                      M.MAV_FRAME_BODY_FRD))
        v.fuse(clock[0])                          # as the next tick: the scan into the tracker
        obs = v.tracker.obstacles(clock[0], 1.0)
        on = np.hypot(*(obs.pos_m[:, :2] - centre).T) < r + 0.2
        assert on.any(), k
        smallest = min(smallest, float(obs.radius_m[on].max()))
        edge = np.hypot(obs.pos_m[:, 0], obs.pos_m[:, 1] - north) - obs.radius_m
        behind = max(behind, float(edge.min()) - (6.0 - r - north))
    assert smallest > 0.25
    assert behind < 0.11
    assert np.any(np.hypot(*(obs.pos_m[:, :2] - centre).T) <= obs.radius_m)     # the pole's centre is inside
    assert sum(v.dropped.values()) == 0


def test_pieces_of_a_wall_are_still_whatever_their_cut_does() -> None:
    """A 2 m wall seen from a vehicle flying along it: the cut into max_width_m pieces falls elsewhere each
    scan (it starts where the visible part starts), so the pieces' centres slide along the wall. Those tracks
    would chase the vehicle; pieces of a wall are still. A compact mover beside it keeps its velocity."""
    from companion.perception.clusters import cluster, cluster_runs, wall_pieces
    from companion.perception.tracker import Tracker, TrackerConfig

    cfg = TrackerConfig()
    tr = Tracker(cfg)
    for k in range(12):
        t = 0.05 * k
        start = -1.0 + 0.1 * k                          # the visible part of the wall begins further on each scan
        wall = np.column_stack([np.arange(start, 1.0, 0.05), np.full_like(np.arange(start, 1.0, 0.05), 2.5),
                                np.ones_like(np.arange(start, 1.0, 0.05))])
        mover = np.array([[3.0 + 0.5 * t, 0.0, 1.0], [3.1 + 0.5 * t, 0.0, 1.0], [3.2 + 0.5 * t, 0.0, 1.0]])
        pts = np.concatenate([wall, mover])
        runs = cluster_runs(pts, cfg)
        centres, radii = cluster(pts, cfg, np.array([0.0, 0.0, 1.0]), None, runs)
        walls = wall_pieces(pts, runs[0], cfg)
        assert walls.tolist() == [True] * (len(walls) - 1) + [False]     # the wall's pieces, then the mover
        tr.update(centres, radii, t, structure=walls)
    ob = tr.obstacles(0.55, 1.0)
    on_wall = np.abs(ob.pos_m[:, 1] - 2.5) < 0.5
    assert on_wall.any() and np.allclose(ob.vel_mps[on_wall], 0.0)
    mover = np.argmin(np.abs(ob.pos_m[:, 0] - 3.4) + np.abs(ob.pos_m[:, 1]))
    assert ob.vel_mps[mover, 0] > 0.2                   # the compact mover keeps its measured velocity
