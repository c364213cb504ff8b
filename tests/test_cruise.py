"""Cruise (planning/cruise.py), escape (planning/escape.py) and the pieces the harness sees long boxes as."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.eval.harness import HarnessConfig, fly
from companion.guidance.guidance import Guidance
from companion.planning import make_planner
from companion.planning.cruise import (
    Cruise,
    CruiseConfig,
    limit_velocity,
    nearest_offsets,
    stop_speed,
)
from companion.planning.escape import Escape, EscapeConfig, way_blocked
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import load_scenario
from companion.world.shapes import Shape, World, WorldObstacle

AF = load_airframe("ardrone2-indoor")
DECEL = 0.5 * 9.80665 * math.tan(AF.max_tilt_rad)


def test_stop_speed_stops_within_the_room() -> None:
    clear = np.array([0.0, 0.1, 0.5, 1.0, 5.0])
    v = stop_speed(clear, DECEL, 0.2, 0.1)
    travelled = v * 0.2 + v * v / (2 * DECEL)                # latency, then braking at DECEL
    np.testing.assert_allclose(travelled, np.maximum(clear - 0.1, 0.0), atol=1e-12)
    assert v[0] == 0.0 and v[1] == 0.0 and np.all(np.diff(v[1:]) > 0)


def test_nearest_offsets_reach_the_cylinder() -> None:
    obs = Obstacles.build([[2.0, 0.0, 1.0], [0.0, 0.0, 5.0]], [0.5, 0.5], half_height_m=[1.0, 1.0])
    off, dist = nearest_offsets(np.array([0.0, 0.0, 1.0]), obs)
    np.testing.assert_allclose(off[0], [1.5, 0.0, 0.0])      # beside the first: horizontally to its face
    np.testing.assert_allclose(off[1], [0.0, 0.0, 3.0])      # under the second: up to its bottom
    np.testing.assert_allclose(dist, [1.5, 3.0])


def _nearest_one(rel: list[float], r: float, h: float) -> list[float]:
    """One cylinder's nearest point from the vehicle, by the textbook case split (scalars)."""
    d = float(np.hypot(rel[0], rel[1]))
    s = (d - r) / max(d, 1e-12) if d > r else 0.0
    dz = abs(rel[2]) - h
    return [rel[0] * s, rel[1] * s, math.copysign(1.0, rel[2]) * dz if dz > 0 else 0.0]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(-4, 4), st.floats(0.0, 1.0),
                          st.floats(0.0, 2.0)), min_size=1, max_size=8),
       st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, 2)))
@example(obs=[(0.0, 0.0, 0.0, 0.0, 0.0), (-0.0, 0.0, -0.0, 0.0, 0.0)], pos=(0.0, 0.0, 0.0))   # z = -0.0, h = 0
def test_nearest_offsets_are_the_case_split_to_the_bit(obs, pos) -> None:  # type: ignore[no-untyped-def]
    """The vectorised offsets (one numpy call a step: z - clip(z, -h, h) along z) are the per-cylinder case split
    exactly, the sign of every zero included (a -0.0 would change a setpoint's bytes)."""
    o = Obstacles.build([(x, y, z) for x, y, z, _, _ in obs], [r for *_, r, _ in obs],
                        half_height_m=[h for *_, h in obs])
    p = np.array(pos, dtype=np.float64)
    off, dist = nearest_offsets(p, o)
    want = np.array([_nearest_one((o.pos_m[i] - p).tolist(), float(o.radius_m[i]), float(o.half_height_m[i]))
                     for i in range(len(o))])
    assert off.tobytes() == want.tobytes()
    assert dist.tobytes() == np.sqrt(np.add.reduce(want * want, axis=1)).tobytes()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.05, 0.8), st.floats(-1, 1),
                          st.floats(-1, 1)), min_size=1, max_size=8),
       st.floats(-math.pi, math.pi), st.floats(0.0, 3.0))
# six copies of one face and a pole closing in on it, with a second face at an angle: three passes leave the
# closing pole's bound of 0 broken, which no scaling meets
@example([(0.0, 1.0, 0.5, 0.0, 0.0)] * 6 + [(0.0, 1.0, 0.5, 0.0, -1.0), (0.5, -0.5, 0.25, 0.0, 0.0)], 0.0, 1.0)
def test_limit_velocity_never_closes_faster_than_it_can_stop(obs, heading, speed) -> None:  # type: ignore[no-untyped-def]
    pos = np.array([[x, y, 1.0] for x, y, *_ in obs])
    far = np.hypot(pos[:, 0], pos[:, 1]) > np.array([r for *_, r, _, _ in obs]) + 0.25
    if not far.all():                                         # start outside every obstacle's hull
        return
    o = Obstacles(pos, np.array([[vx, vy, 0.0] for *_, vx, vy in obs]), np.array([r for _, _, r, _, _ in obs]),
                  np.full(len(obs), 1.5))
    state = VehicleState.at([0.0, 0.0, 1.0])
    want = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    cfg = CruiseConfig()
    v = limit_velocity(state, o, want, 0.2, cfg, DECEL)
    off, dist = nearest_offsets(state.pos_m, o)
    u = off / dist[:, None]
    allowed = np.maximum(stop_speed(dist - 0.2, DECEL, cfg.latency_s, cfg.stop_margin_m)
                         + np.minimum((o.vel_mps * u).sum(axis=1), 0.0), 0.0)
    assert np.all(u @ v <= allowed + 1e-6)       # the slides are projections in turn: micrometres per second left
    assert np.linalg.norm(v) <= np.linalg.norm(want) + 1e-9
    if np.all(u @ want <= allowed):                           # nothing to cut: untouched
        np.testing.assert_allclose(v, want)


def test_a_wall_ahead_leaves_the_motion_along_it() -> None:
    wall = Obstacles.build([[0.0, 0.6, 1.0]], [0.2])           # 0.2 m of room beyond the hull
    v = limit_velocity(VehicleState.at([0.0, 0.0, 1.0]), wall, np.array([1.0, 1.0, 0.0]), 0.2, CruiseConfig(), DECEL)
    assert v[0] == pytest.approx(1.0) and v[1] < 0.3          # slides east, barely closes north


def _sp(d: tuple[float, float, float], arrived: bool = False) -> Setpoint:
    return Setpoint(np.zeros(3), np.zeros(3), np.array(d), arrived=arrived)


def test_cruise_ramps_to_speed_and_slows_for_the_goal() -> None:
    c = Cruise.for_airframe(AF, 0.2, planar=True)
    goal = np.array([0.0, 8.0, 1.0])
    y, dt, speeds = 0.0, 0.02, []
    while 8.0 - y > 0.2:                    # a vehicle that flies exactly what it is told
        cmd = c.command(VehicleState.at([0.0, y, 1.0]), Obstacles(), goal, _sp((0, 1, 0)), dt)
        speeds.append(cmd.speed_mps)
        assert cmd.speed_mps <= math.sqrt(2 * c.decel * (8.0 - y)) + c.accel * dt + 1e-9   # can stop at the goal
        y += cmd.vel_mps[1] * dt
    assert 0.0 < speeds[0] <= c.accel * dt + 1e-12
    assert np.max(np.abs(np.diff(speeds))) <= c.accel * dt + 1e-12    # never a step the vehicle cannot fly
    assert max(speeds) == pytest.approx(AF.cruise_speed_mps)
    held = c.command(VehicleState.at([0.0, 7.9, 1.0]), Obstacles(), goal, _sp((0, 1, 0), arrived=True), dt)
    np.testing.assert_allclose(held.pos_m, goal)
    assert held.speed_mps == 0.0


@pytest.mark.parametrize("latency_s", [0.0, 0.2, 0.6, 0.9])
def test_a_vehicle_that_lags_its_commands_arrives_without_overshooting(latency_s: float) -> None:
    """The vehicle flies each command latency_s late (PX4 measured 0.9 s): the approach slows in time, so it is
    at the goal and slow (the service's 0.3 m and 0.3 m/s) before it passes it by the tolerance, and the hold
    then stops it within the tolerance too."""
    c = Cruise.for_airframe(AF, 0.2, planar=True, cfg=CruiseConfig(latency_s=latency_s))
    goal, dt = np.array([0.0, 6.0, 1.0]), 0.02
    late = [0.0] * round(latency_s / dt)               # the commands still on their way
    y, v, t = 0.0, 0.0, 0.0
    while not (abs(6.0 - y) <= 0.3 and abs(v) <= 0.3):
        assert t < 30.0, f"no arrival: {6.0 - y:.2f} m to go at {v:.2f} m/s"
        cmd = c.command(VehicleState.at([0.0, y, 1.0], [0.0, v, 0.0]), Obstacles(), goal,
                        _sp((0, math.copysign(1.0, 6.0 - y), 0)), dt)
        late.append(float(cmd.vel_mps[1]))
        v = late.pop(0)
        y, t = y + v * dt, t + dt
        assert y - 6.0 <= 0.3
    # then the hold: the last speed flown for the latency, braking at the planned deceleration, within 0.3 m
    assert y - 6.0 + abs(v) * latency_s + v * v / (2 * c.decel) <= 0.3


def test_cruise_anchor_pulls_a_drifting_vehicle_back_to_its_line() -> None:
    c = Cruise.for_airframe(AF, 0.2, planar=True)
    goal = np.array([-8.0, 20.0, 1.0])          # more than STRAIGHT_RAD off north: the planner's north is flown
    x = 0.0
    for _ in range(50):                 # flying north while something pushes the vehicle east at 0.2 m/s
        s = VehicleState.at([x, 0.0, 1.0], [0.2, 1.0, 0.0])
        cmd = c.command(s, Obstacles(), goal, _sp((0, 1, 0)), 0.02)
        x += 0.2 * 0.02
    assert cmd.pos_m[0] < x - 0.15      # the position target lies west, on the line it was told to fly
    assert cmd.pos_m[0] >= x - CruiseConfig().max_offset_m - 1e-9
    assert abs(cmd.vel_mps[0]) < 1e-12  # and the feed-forward still points along the path


def test_cruise_anchor_pulls_back_an_estimate_that_drifts_while_its_velocity_reads_still() -> None:
    """As PX4's estimate was seen to: the position drifting east at 0.3 m/s while the estimated east velocity
    reads 0. The anchor lives in the local frame, so the target stays on the line instead of following."""
    c = Cruise.for_airframe(AF, 0.2, planar=True)
    goal = np.array([-8.0, 20.0, 1.0])
    x = y = 0.0
    for _ in range(100):
        s = VehicleState.at([x, y, 1.0], [0.0, 1.0, 0.0])
        cmd = c.command(s, Obstacles(), goal, _sp((0, 1, 0)), 0.02)
        x += 0.3 * 0.02
        y += 1.0 * 0.02
    assert x > 0.55
    assert cmd.pos_m[0] == pytest.approx(max(x - CruiseConfig().max_offset_m, 0.0) + 0.3 * 0.02, abs=0.01)


def test_a_candidate_near_the_goals_direction_flies_the_goals_own_when_the_way_is_clear() -> None:
    """0.65 m east of the line, 10 m short of the goal: the planner's nearest candidate is north (3.7 degrees
    off). The cruise flies straight at the goal instead, unless something stands near that way, or the
    planner's direction is further off than STRAIGHT_RAD (it is going round something)."""
    here, goal = VehicleState.at([0.65, 0.0, 1.0]), np.array([0.0, 10.0, 1.0])      # (at rest: the first step)
    u = (goal - here.pos_m) / np.linalg.norm(goal - here.pos_m)
    c = Cruise.for_airframe(AF, 0.2, planar=True)
    v = c.command(here, Obstacles(), goal, _sp((0, 1, 0)), 0.02).vel_mps
    assert v[0] < 0 and abs(v[0] / v[1] - u[0] / u[1]) < 1e-9               # along the goal's direction
    c.reset()
    pole = Obstacles.build([[0.3, 3.0, 1.0]], [0.1])                         # 0.3 m from that way
    v = c.command(here, pole, goal, _sp((0, 1, 0)), 0.02).vel_mps
    assert v[0] == 0.0 and v[1] > 0                                          # the planner's north
    c.reset()
    d = (math.sin(-0.3), math.cos(-0.3), 0.0)                                # 17 degrees west of north
    v = c.command(here, Obstacles(), goal, _sp(d), 0.02).vel_mps
    assert abs(v[0] / v[1] - d[0] / d[1]) < 1e-9


def test_escape_places_virtual_obstacles_only_where_progress_stalls() -> None:
    e = Escape(EscapeConfig(stall_s=2.0), 0.2, planar=True)
    goal = np.array([0.0, 5.0, 1.0])
    wall = Obstacles.build([[-0.6, 4.0, 1.0], [0.0, 4.0, 1.0], [0.6, 4.0, 1.0]], 0.35, half_height_m=1.5)
    assert not any(e.update(t, np.array([0.0, t, 1.0]), goal, wall) for t in np.arange(0.0, 3.0, 0.1))  # moving
    stalled = [e.update(3.0 + t, np.array([0.0, 3.0, 1.0]), goal, wall) for t in np.arange(0.0, 4.5, 0.1)]
    assert sum(stalled) == 2 and len(e.centres) == 2          # one per 2 s of no progress
    np.testing.assert_allclose(e.centres[0], [0.0, 3.0 + 0.4 + 0.3, 1.0])
    seen = e.augment(Obstacles.build([[1.0, 1.0, 1.0]], [0.3]), 1.0)
    assert len(seen) == 3 and seen.radius_m[-1] == pytest.approx(0.4)
    e.reset()
    assert len(e.centres) == 0
    held = Escape(EscapeConfig(stall_s=2.0), 0.2, planar=True)      # time held (failsafes) is no stall
    fired = []
    for k, t in enumerate(np.arange(0.0, 10.0, 0.1)):
        if k % 10:
            held.hold()                      # 9 ticks of 10 held: 1 s of flying in 10
        fired.append(held.update(t, np.array([0.0, 1.0, 1.0]), goal, wall))
    assert not any(fired)
    near = Escape(EscapeConfig(stall_s=1.0), 0.2, planar=True)     # stalled next to the goal: never covers it
    assert not any(near.update(t, np.array([0.0, 4.0, 1.0]), goal, wall) for t in np.arange(0.0, 5.0, 0.1))


def test_a_stall_on_a_free_way_to_the_goal_is_a_slow_approach_not_a_minimum() -> None:
    """Past the goal and turning back (the wall behind): nothing lies between, so nothing is placed; the same
    stall with the wall across the way places one."""
    goal = np.array([0.0, 5.0, 1.0])
    wall = Obstacles.build([[-0.6, 4.2, 1.0], [0.0, 4.2, 1.0], [0.6, 4.2, 1.0]], 0.35, half_height_m=1.0)
    free = Escape(EscapeConfig(stall_s=1.0), 0.2, planar=False)
    beyond = np.array([0.2, 6.4, 2.0])
    assert not any(free.update(t, beyond, goal, wall) for t in np.arange(0.0, 6.0, 0.1))
    assert len(free.centres) == 0
    blocked = Escape(EscapeConfig(stall_s=1.0), 0.2, planar=False)
    before = np.array([0.0, 2.5, 1.0])
    assert any(blocked.update(t, before, goal, wall) for t in np.arange(0.0, 6.0, 0.1))


@settings(max_examples=80, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.1, 1.0), st.floats(0.0, 0.5))
def test_way_blocked_agrees_with_the_distance_from_the_segment(cx: float, cy: float, r: float, clear: float) -> None:
    """One upright cylinder and the segment (-4, 0, 1) -> (4, 0, 1): blocked exactly when the cylinder comes
    within clear of the line (sampled every 1 cm here, so to within that)."""
    ob = Obstacles.build([[cx, cy, 1.0]], r, half_height_m=1.0)
    got = way_blocked(np.array([-4.0, 0.0, 1.0]), np.array([4.0, 0.0, 1.0]), ob, clear, False, step_m=0.01,
                      max_samples=1000)
    gap = abs(cy) - r
    if abs(gap - clear) > 0.01:
        assert got == (gap < clear)
    high = Obstacles.build([[cx, cy, 4.0]], r, half_height_m=1.0)         # above the way: only planar sees it
    assert not way_blocked(np.array([-4.0, 0.0, 1.0]), np.array([4.0, 0.0, 1.0]), high, clear, False)
    if abs(gap - clear) > 0.05:
        assert way_blocked(np.array([-4.0, 0.0, 1.0]), np.array([4.0, 0.0, 1.0]), high, clear, True) == (gap < clear)


def test_escape_gets_the_apf_out_of_the_local_minimum() -> None:
    sc = load_scenario("wall-9")             # the thesis's A = 100 without cones stalls in front of a wide wall
    planner = make_planner("apf", overrides={"A": 100.0})
    stuck = fly(sc, planner, HarnessConfig(escape=EscapeConfig(stall_s=0.0), max_time_s=40.0))
    out = fly(sc, planner, HarnessConfig())
    assert not stuck.metrics.reached_goal and not stuck.metrics.collided
    assert out.metrics.reached_goal and not out.metrics.collided


def test_long_boxes_are_seen_in_pieces() -> None:
    bar = WorldObstacle(Shape.BOX, (0.0, 4.0, 1.0), (1.7, 0.2, 1.0))
    pole = WorldObstacle(Shape.CYLINDER, (2.0, 0.0, 1.0), (0.3, 0.3, 1.0))
    owner, offset, radius, hh = World([bar, pole]).pieces(0.8)
    assert owner.tolist() == [0, 0, 0, 0, 0, 1]               # 3.4 m in pieces of at most 0.8 m: 5
    np.testing.assert_allclose(offset[:5, 0], np.linspace(-1.36, 1.36, 5), atol=1e-12)
    np.testing.assert_allclose(radius[:5], math.hypot(0.34, 0.2))
    assert radius[5] == pytest.approx(0.3) and hh.tolist() == [1.0] * 6
    # every point of the bar's top face lies inside some piece's cylinder
    xs = np.linspace(-1.7, 1.7, 50)
    for y in (3.8, 4.2):
        d = np.hypot(xs[:, None] - offset[None, :5, 0], y - 4.0)
        assert np.all(d.min(axis=1) <= radius[0] + 1e-9)


def test_tracks_stay_bounded_whatever_arrives() -> None:
    from companion.perception.tracker import Tracker, TrackerConfig

    tr = Tracker(TrackerConfig(max_tracks=50))
    rng = np.random.default_rng(3)
    for k in range(20):                      # 20 scans of 30 far-apart clusters each, never the same twice
        centres = np.column_stack([rng.uniform(-500, 500, (30, 2)), np.ones(30)])
        tr.update(centres, np.full(30, 0.1), 0.01 * k)
        assert len(tr.seen_s) <= 50
    assert tr.seen_s.min() >= 0.01 * 18     # the newest scans kept: the last one whole, the one before in part
    assert len(tr.obstacles(0.2, 1.0)) == 50


@pytest.mark.parametrize(("name", "planar", "radius"), [
    ("apf-cc", True, None), ("apf-cc-3d", False, None), ("bendyruler", True, "airframe"), ("gnn", None, None),
])
def test_cruise_and_escape_follow_the_shape_the_planner_declares(name: str, planar: bool | None,
                                                                radius: str | None) -> None:
    """Shaped planners (APF) give their dims and hull radius, rate planners (GNN) get neither governor,
    any other planner is planar with the airframe's collision radius."""
    af = load_airframe("ardrone2-indoor")
    planner = make_planner(name)
    g = Guidance(planner, af)
    cruise, escape = g.cruise, g.escape
    if planar is None:
        assert cruise is None and escape is None
        return
    assert cruise is not None and escape is not None
    want = af.collision_radius_m if radius == "airframe" else planner.params.robot_radius_m  # type: ignore[attr-defined]
    assert cruise.planar is planar and escape.planar is planar
    assert cruise.radius == pytest.approx(want) and escape.clear_m == pytest.approx(want + 0.1)
