"""Range readings that arrive together are one frame; velocity only from frames far enough apart, and bounded;
a proximity sector's reading is the arc it covers; every range source reaches the GNN's points."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ConfigError, load_service_config
from companion.mavlink.fake import FakeLink
from companion.perception.points import MAX_ARC_POINTS, PROXIMITY_SECTOR_RAD, distance_sensor_arc
from companion.perception.tracker import Tracker, TrackerConfig
from companion.service.fusion import VehicleView

FACING_NORTH = M.MAVLink_attitude_quaternion_message(0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)   # NED yaw 0


class View:
    """A VehicleView on a FakeLink (the autopilot at 1/1), on a clock the test sets (seconds); after each
    message the view is fused as a tick does, so the tracker is what a tick right after it sees."""

    def __init__(self, cfg: TrackerConfig | None = None) -> None:
        self.t = 0.0
        self.v = VehicleView(1, 1, Tracker(cfg or TrackerConfig()), lambda: self.t)
        self.link = FakeLink()
        self.link.start(self.v.handle)

    def feed(self, msg: Any, src: tuple[int, int] = (1, 1)) -> None:
        self.link.feed(msg, *src)
        self.v.fuse(self.t)

    def state(self, ms: int, north_m: float = 0.0, east_m: float = 0.0) -> None:
        self.t = ms / 1000.0
        self.feed(M.MAVLink_local_position_ned_message(ms, north_m, east_m, -1.0, 0, 0, 0))

    def sectors(self, ms: int, cm: dict[int, int], max_cm: int = 2000, gap_ms: int = 1) -> list[float]:
        """ArduPilot's proximity burst: eight DISTANCE_SENSOR, ids 10 + sector, gap_ms apart, an empty
        sector at max_distance; returns the fastest track's speed after each message."""
        fastest = []
        for o in range(8):
            self.t = (ms + o * gap_ms) / 1000.0
            self.feed(M.MAVLink_distance_sensor_message(ms + o * gap_ms, 20, max_cm, cm.get(o, max_cm),
                                                        M.MAV_DISTANCE_SENSOR_LASER, 10 + o, o, 0))
            fastest.append(_fastest(self.v.tracker))
        return fastest


def _fastest(tr: Tracker) -> float:
    return float(np.sqrt((tr.vel * tr.vel).sum(axis=1)).max(initial=0.0))


def test_a_burst_of_eight_sectors_1ms_apart_is_one_frame_and_one_still_track() -> None:
    """A 0.1 m pole 0.6 m away on the border of sectors 0 and 1: both read its nearest point, 0.5 m. Sector
    by sector, the second reading 1 ms after the first made a track of 70 m/s, extrapolated metres away,
    and a new track every burst (ten after a second); as frames, one still track on the pole."""
    w = View()
    w.feed(FACING_NORTH)
    w.state(0)
    bound = w.v.tracker.cfg.max_obstacle_speed_mps
    speeds: list[float] = []
    for burst in range(10):                              # 1 s: sectors at 10 Hz, state at 50 Hz
        for k in range(5):
            ms = 100 * burst + 20 * k + 20
            w.state(ms)
            if k == 0:
                speeds += w.sectors(ms, {0: 50, 1: 50})
    tr = w.v.tracker
    assert len(tr.pos) == 1 and _fastest(tr) < 1e-9
    assert max(speeds) <= bound + 1e-9
    pole_surface = 0.5 * np.array([math.sin(math.pi / 8), math.cos(math.pi / 8)])     # ENU, bearing 22.5 deg
    assert np.hypot(*(tr.pos[0, :2] - pole_surface)) <= tr.radius[0]
    obs = tr.obstacles(w.t + 0.5, 1.0)                   # half a second on: still where the pole is
    assert np.allclose(obs.pos_m[:, :2], tr.pos[:, :2])
    assert sum(w.v.dropped.values()) == 0


def test_a_frame_folded_message_by_message_is_the_frame_folded_once() -> None:
    cfg = TrackerConfig()
    rng = np.random.default_rng(5)
    before = rng.uniform(-3, 3, size=(4, 3))
    a, b = rng.uniform(-3, 3, size=(2, 3)), rng.uniform(-3, 3, size=(3, 3))
    once, grown = Tracker(cfg), Tracker(cfg)
    for tr in (once, grown):
        tr.update(before, np.full(4, 0.2), 0.0)
    grown.update(a, np.full(2, 0.2), 0.1, frame=7)
    grown.update(b[:1], np.full(1, 0.2), 0.1, frame=8)   # another frame: this one starts afresh ...
    grown.update(np.vstack([a, b]), np.full(5, 0.2), 0.1, frame=8)    # ... and grows
    once.update(a, np.full(2, 0.2), 0.1)
    once.update(np.vstack([a, b]), np.full(5, 0.2), 0.1)
    for name in ("pos", "vel", "radius", "seen_s", "ref_pos", "ref_s", "extent"):
        assert np.array_equal(getattr(once, name), getattr(grown, name), equal_nan=True), name


def test_velocity_is_measured_only_over_min_velocity_dt_and_from_the_last_measured_observation() -> None:
    tr = Tracker(TrackerConfig(velocity_alpha=1.0))
    tr.update(np.array([[0.0, 2.0, 1.0]]), np.array([0.2]), 0.0)
    tr.update(np.array([[0.3, 2.0, 1.0]]), np.array([0.2]), 0.01)        # 10 ms: says nothing of velocity
    assert np.all(tr.vel == 0.0) and tr.pos[0, 0] == 0.3
    tr.update(np.array([[0.1, 2.0, 1.0]]), np.array([0.2]), 0.1)         # from t = 0: 0.1 m in 0.1 s
    assert tr.vel[0] == pytest.approx([1.0, 0.0, 0.0])
    tr.update(np.array([[5.0, 2.0, 1.0]]), np.array([0.2]), 0.2)         # out of the gate: a new track
    tr.update(np.array([[0.7, 2.0, 1.0]]), np.array([0.2]), 0.25)        # 0.6 m in 0.15 s: 4 m/s, too fast
    assert len(tr.pos) == 2 and float(np.linalg.norm(tr.vel[0])) == pytest.approx(tr.cfg.max_obstacle_speed_mps)
    assert tr.vel[0, 0] > 0 and tr.vel[0, 1] == 0.0


@settings(max_examples=120, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 30), top=st.floats(0.1, 10.0),
       alpha=st.floats(0.01, 1.0))
def test_no_track_is_ever_faster_than_the_bound(seed: int, steps: int, top: float, alpha: float) -> None:
    """Random frames (obstacles jumping about a few places, bursts a millisecond apart, repeated stamps,
    long gaps): no track's velocity, nor any obstacle the planner gets, is ever faster than the bound, and
    no extrapolated obstacle is further from where its track was seen than the bound allows."""
    rng = np.random.default_rng(seed)
    cfg = TrackerConfig(max_obstacle_speed_mps=top, velocity_alpha=alpha)
    tr = Tracker(cfg)
    t = 0.0
    for _ in range(steps):
        t += float(rng.choice([0.0, 0.001, 0.005, 0.03, 0.05, 0.1, 0.7]))
        m = int(rng.integers(0, 6))
        centres = rng.normal(0, 0.5, size=(m, 3)) + rng.choice([-2.0, 0.0, 2.0], size=(m, 1))
        tr.update(centres, rng.uniform(0.05, 1.2, m), t, frame=int(rng.integers(0, 3)) or None)
        assert _fastest(tr) <= top * (1 + 1e-12)
        later = t + float(rng.uniform(0, 1))
        obs = tr.obstacles(later, 1.0)
        assert np.all(np.sqrt((obs.vel_mps ** 2).sum(axis=1)) <= top * (1 + 1e-12))
        live = (later - tr.seen_s) <= cfg.memory_s
        drift = np.hypot(*(obs.pos_m[:, :2] - tr.pos[live, :2]).T)
        assert np.all(drift <= top * (later - tr.seen_s[live]) + 1e-9)


def _bearing_cw(rel: np.ndarray) -> np.ndarray:
    """Clockwise angle from north (radians) of ENU offsets (K, 2)."""
    return np.arctan2(rel[:, 0], rel[:, 1])


@settings(max_examples=200, deadline=None)
@given(orientation=st.integers(0, 7), cm=st.integers(21, 65534), yaw=st.floats(-math.pi, math.pi),
       spacing=st.floats(0.02, 1.0), fov=st.sampled_from([0.0, 0.05, 0.5, 2.0, 7.0, math.nan]),
       east=st.floats(-50, 50))
def test_a_sector_reading_is_an_arc_at_its_range_across_the_whole_sector(orientation: int, cm: int, yaw: float,
                                                                        spacing: float, fov: float,
                                                                        east: float) -> None:
    msg = M.MAVLink_distance_sensor_message(0, 20, 65535, cm, 0, 10, orientation, 0, fov)
    pos = np.array([east, 3.0, 1.5])
    ned_yaw = math.pi / 2 - yaw                          # the vehicle's ENU heading yaw
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    got = distance_sensor_arc(msg, pos, quat, spacing)
    assert got is not None
    pts, half = got
    width = min(fov, 2 * math.pi) if math.isfinite(fov) and fov > 0 else PROXIMITY_SECTOR_RAD
    d = cm / 100.0
    assert 2 <= len(pts) <= MAX_ARC_POINTS and half.shape == (len(pts),)
    assert np.allclose(np.linalg.norm(pts - pos, axis=1), d, rtol=1e-12, atol=1e-9)
    assert np.allclose(pts[:, 2], pos[2])
    off = np.remainder(_bearing_cw(pts[:, :2] - pos[:2]) - ned_yaw - orientation * math.pi / 4 + math.pi,
                       2 * math.pi) - math.pi
    if width < 2 * math.pi - 1e-9:                       # within the sector, its ends on the edges
        assert np.all(np.abs(off) <= width / 2 + 1e-9)
        assert abs(off[0]) == pytest.approx(width / 2, abs=1e-9)
        assert abs(off[-1]) == pytest.approx(width / 2, abs=1e-9)
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(step <= max(spacing, width * d / (MAX_ARC_POINTS - 1)) + 1e-9)
    assert np.allclose(half, width * d / (len(pts) - 1) / 2)


def test_a_narrow_beam_stays_a_point_and_nothing_seen_is_no_arc() -> None:
    pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
    beam = M.MAVLink_distance_sensor_message(0, 20, 800, 300, 0, 2, M.MAV_SENSOR_ROTATION_ROLL_180, 0)
    got = distance_sensor_arc(beam, pos, quat, 0.15)
    assert got is not None and len(got[0]) == 1 and got[1][0] == 0.0
    assert np.allclose(got[0][0], [3.0, 0.0, 0.0])
    for cm in (0, 800, 900, 65535, 10):                  # no reading, at/beyond max, below min
        assert distance_sensor_arc(M.MAVLink_distance_sensor_message(0, 20, 800, cm, 0, 2, 0, 0), pos, quat,
                                   0.15) is None


def test_the_arc_covers_a_pole_off_the_sectors_centre_where_a_centre_point_missed_it() -> None:
    """A 0.15 m pole 20 degrees right of sector 0's centre, 2 m away: the centre-bearing point was 0.69 m
    off it; an arc point lies within half a spacing of its nearest surface, and an obstacle covers it."""
    w = View()
    w.feed(FACING_NORTH)
    w.state(0)
    w.sectors(20, {0: 200})
    surface = 2.0 * np.array([math.sin(math.radians(20)), math.cos(math.radians(20))])
    pts, _ = w.v.points["sector"]
    spacing = float(np.linalg.norm(pts[1] - pts[0]))
    assert float(np.hypot(*(pts[:, :2] - surface).T).min()) <= spacing / 2 + 1e-9
    assert np.hypot(*(np.array([0.0, 2.0]) - surface)) > 0.65          # where the point at the centre was
    obs = w.v.tracker.obstacles(w.t, 1.0)
    assert np.any(np.hypot(*(obs.pos_m[:, :2] - surface).T) <= obs.radius_m)


@settings(max_examples=40, deadline=None)
@given(max_cm=st.integers(100, 60000), over=st.integers(0, 5000), orientation=st.integers(0, 7),
       inside=st.floats(0.05, 0.95))
def test_a_sector_at_or_beyond_max_is_clear_and_one_inside_is_obstacles_along_its_arc(
        max_cm: int, over: int, orientation: int, inside: float) -> None:
    """ArduPilot's sector conventions with arcs: a reading at or beyond max_distance is nothing seen (no
    obstacle, range fresh); one inside is obstacles that each hold part of the sector's arc at its range,
    and together cover the whole arc."""
    w = View()
    w.feed(FACING_NORTH)
    w.state(20)
    w.t = 0.04
    w.feed(M.MAVLink_distance_sensor_message(40, 20, max_cm, min(max_cm + over, 65534), 0, 10 + orientation,
                                             orientation, 0))
    assert len(w.v.tracker.obstacles(w.t, 1.0)) == 0 and w.v.range_t == w.t
    cm = max(21, int(max_cm * inside))
    w.t = 0.041
    w.feed(M.MAVLink_distance_sensor_message(41, 20, max_cm, cm, 0, 10 + orientation, orientation, 0))
    obs = w.v.tracker.obstacles(w.t, 1.0)
    pts, _ = w.v.points["sector"]
    assert len(obs) >= 1 and len(pts) >= 2
    d = cm / 100.0
    inside_any = np.hypot(pts[:, None, 0] - obs.pos_m[None, :, 0], pts[:, None, 1] - obs.pos_m[None, :, 1]) \
        <= obs.radius_m[None, :] + 1e-9
    assert inside_any.any(axis=1).all()                  # every arc point is in some obstacle
    reach = np.hypot(obs.pos_m[:, 0], obs.pos_m[:, 1])
    assert np.all(reach + obs.radius_m >= d - 1e-9) and np.all(reach - obs.radius_m <= d + 1e-9)
    off = np.remainder(_bearing_cw(obs.pos_m[:, :2]) - orientation * math.pi / 4 + math.pi, 2 * math.pi) - math.pi
    assert np.all(np.abs(off) <= PROXIMITY_SECTOR_RAD / 2 + np.arcsin(np.minimum(obs.radius_m / reach, 1)) + 1e-9)


def test_the_gnn_sees_sector_and_3d_points_with_no_scan_at_all() -> None:
    """ArduPilot's sectors only: the GNN's sensed points had nothing in every tick; now the arcs' points,
    and OBSTACLE_DISTANCE_3D's points as well."""
    w = View()
    w.feed(FACING_NORTH)
    w.state(20)
    assert len(w.v.sensed_points(w.t, 0.5)) == 0
    w.sectors(40, {2: 300})                              # 3 m east
    pts = w.v.sensed_points(w.t, 0.5)
    assert len(pts) >= 2 and np.allclose(np.hypot(pts[:, 0], pts[:, 1]), 3.0)
    assert np.all(pts[:, 0] > 2.7)
    w.t = 0.06
    for i, (x, y) in enumerate(((2.0, 0.0), (0.0, -2.5))):       # body FRD: ahead (north), left (west)
        w.feed(M.MAVLink_obstacle_distance_3d_message(60, 0, M.MAV_FRAME_BODY_FRD, i, x, y, 0.0, 0.1, 20.0))
    three_d, t3 = w.v.points["3d"]
    assert t3 == w.t and np.allclose(three_d[:, :2], [[0.0, 2.0], [-2.5, 0.0]])
    assert len(w.v.sensed_points(w.t, 0.5)) == len(pts) + 2
    w.feed(M.MAVLink_obstacle_distance_3d_message(60, 0, M.MAV_FRAME_BODY_FRD, 1, 30.0, 0.0, 0.0, 0.1, 20.0))
    assert np.allclose(w.v.points["3d"][0][:, :2], [[0.0, 2.0]])      # point 1 now sees nothing within range
    assert sum(w.v.dropped.values()) == 0
    w.feed(M.MAVLink_obstacle_distance_3d_message(60, 0, M.MAV_FRAME_BODY_FRD, 1, 0.0, -2.5, 0.0, 0.1, 20.0))
    assert len(w.v.sensed_points(w.t + 1.0, 0.5)) == 0   # all stale a second on
    assert len(w.v.tracker.pos) >= 3                     # the arc's obstacles and both 3-D points


def test_range_messages_before_the_first_position_wait_and_are_not_dropped() -> None:
    w = View()
    for i in range(3):
        w.t = 0.01 * i
        w.feed(M.MAVLink_obstacle_distance_message(i * 10_000, 0, [300] * 72, 5, 10, 4000, 5.0, 0.0,
                                                   M.MAV_FRAME_BODY_FRD))
    w.feed(M.MAVLink_distance_sensor_message(0, 20, 2000, 300, 0, 10, 0, 0))
    w.feed(M.MAVLink_obstacle_distance_3d_message(0, 0, M.MAV_FRAME_BODY_FRD, 1, 2.0, 0.0, 0.0, 0.1, 20.0))
    v = w.v
    assert sum(v.dropped.values()) == 0 and len(v.tracker.pos) == 0 and not v.points
    assert v.waiting == {"OBSTACLE_DISTANCE": 3, "DISTANCE_SENSOR": 1, "OBSTACLE_DISTANCE_3D": 1}
    w.feed(M.MAVLink_obstacle_distance_message(0, 0, [300] * 72, 5, 10, 4000, 5.0, 0.0,
                                               M.MAV_FRAME_BODY_OFFSET_NED))
    assert v.dropped["OBSTACLE_DISTANCE"] == 1           # a broken scan is still bad input, position or not


def test_the_velocity_limits_are_validated_by_name() -> None:
    for kw in ({"max_obstacle_speed_mps": 0.0}, {"max_obstacle_speed_mps": math.inf}, {"max_obstacle_speed_mps": -1.0},
               {"min_velocity_dt_s": 0.01}, {"min_velocity_dt_s": math.nan}):
        name = next(iter(kw))
        with pytest.raises(ValueError, match=rf"perception\.{name}="):
            TrackerConfig(**kw).validate()                # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"perception\.max_obstacle_speed_mps"):
        load_service_config(None, **{"perception.max_obstacle_speed_mps": 500.0})
    assert TrackerConfig(max_obstacle_speed_mps=0.5, min_velocity_dt_s=0.1).validate().max_obstacle_speed_mps == 0.5


def test_a_burst_cut_short_still_sees_every_sector_and_nothing_seen_clears_one() -> None:
    """ArduPilot stops a burst when the link has no room: the sectors it did not send this time stand from
    the frame before (for the tracker and the GNN alike), a sector that now reads max_distance is clear,
    and readings older than CARRY_S stand for nothing."""
    w = View()
    w.feed(FACING_NORTH)
    w.state(20)
    w.sectors(40, {0: 300, 4: 300})                      # poles 3 m north and 3 m south
    full = w.v.sensed_points(w.t, 0.5)
    assert np.any(full[:, 1] > 2.5) and np.any(full[:, 1] < -2.5)
    w.t = 0.14                                           # the next burst: sector 0 only, then cut short
    w.feed(M.MAVLink_distance_sensor_message(140, 20, 2000, 300, 0, 10, 0, 0))
    pts = w.v.sensed_points(w.t, 0.5)
    assert len(pts) == len(full) and np.any(pts[:, 1] < -2.5)                 # the south pole still stands
    obs = w.v.tracker.obstacles(w.t, 1.0)
    assert np.all(w.t - w.v.tracker.seen_s == 0.0) and np.any(obs.pos_m[:, 1] < -2.5)
    w.t = 0.141
    w.feed(M.MAVLink_distance_sensor_message(141, 20, 2000, 2000, 0, 14, 4, 0))   # sector 4: nothing now
    pts = w.v.sensed_points(w.t, 0.5)
    assert len(pts) and not np.any(pts[:, 1] < -2.5)
    south = w.v.tracker.pos[:, 1] < -2.5
    assert np.all(w.v.tracker.seen_s[south] < w.t)      # not seen in this frame: the tracker's memory only
    w.t = 0.5                                            # a frame long after: nothing stands from before
    w.feed(M.MAVLink_distance_sensor_message(500, 20, 2000, 2000, 0, 13, 3, 0))
    assert len(w.v.sensed_points(w.t, 0.5)) == 0
