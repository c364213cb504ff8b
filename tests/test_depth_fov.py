"""A depth camera's limited field of view: the guard bounds the speed into space the last frame did not see by the
stop speed for what was seen, and the heading turns toward the planned direction at the airframe's yaw rate."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig, load_service_config
from companion.core import frames
from companion.core.camera import Intrinsics
from companion.core.ros2 import DepthFrame
from companion.core.state import Obstacles, VehicleState
from companion.guidance.guard import ClearanceGuard
from companion.guidance.look import Look, turn_toward, wrap_pi
from companion.guidance.response import Response
from companion.perception.depth import DepthInputConfig
from companion.perception.view import RAY_STEP_M, SeenSpace, SeenView
from companion.planning.cruise import stop_speed
from companion.vehicle.airframe import load_airframe
from tests.camera_helpers import camera_service

INTR = Intrinsics.from_fov(106, 60, 87.0, 58.0)
RESP = Response(0.2, 2.0, 1.0)
TICK_S = 0.02
RADIUS_M, MARGIN_M = 0.2, 0.1
NONE = Obstacles.build(np.zeros((0, 3)), np.zeros(0))


def _view(yaw_rad: float, depth_m: float | np.ndarray = 0.0, pos: tuple[float, float, float] = (0.0, 0.0, 1.0)
          ) -> SeenView:
    """A level camera 0.1 m ahead of the vehicle's centre, the vehicle heading yaw_rad (ENU); depth 0: no return."""
    img = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (INTR.height_px, INTR.width_px))
    rot = frames.quat_to_matrix(frames.euler_to_quat(0.0, 0.0, yaw_rad))
    return SeenView.of_frame(np.array(img), INTR, 1, np.array(pos), rot, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), 10.0)


def _heading(a_rad: float, elev_rad: float = 0.0) -> np.ndarray:
    return np.array([math.cos(elev_rad) * math.cos(a_rad), math.cos(elev_rad) * math.sin(a_rad), math.sin(elev_rad)])


def _at_rest() -> VehicleState:
    return VehicleState.at(np.array([0.0, 0.0, 1.0]), np.zeros(3))


def _cap(view: SeenView, d: np.ndarray, slack_m: float = 0.0) -> float:
    """The stop speed for the space seen along d (and slack_m more), with nothing in flight (the loosest the
    guard allows)."""
    room = view.seen_m(np.array([0.0, 0.0, 1.0]), d) + slack_m - RADIUS_M - MARGIN_M
    return float(stop_speed(np.array([room]), RESP.decel_mps2, TICK_S, 0.0)[0])


def test_the_view_is_seen_to_the_depth_within_the_field_and_not_at_all_outside_it() -> None:
    view = _view(0.0, 3.0)             # a wall 3 m ahead (depth along the axis) over the whole image
    assert view.seen_m(np.array([0.0, 0.0, 1.0]), _heading(0.0)) == pytest.approx(3.0, abs=0.06)
    assert view.seen_m(np.array([0.0, 0.0, 1.0]), _heading(math.radians(30))) == \
        pytest.approx(3.0 / math.cos(math.radians(30)), abs=0.1)
    for a in (60.0, 90.0, 180.0, -60.0):   # beyond the 43.5-degree half field: not seen past the lens
        assert view.seen_m(np.array([0.0, 0.0, 1.0]), _heading(math.radians(a))) <= 0.1
    assert view.seen_m(np.array([0.0, 0.0, 1.0]), _heading(0.0, math.radians(45))) <= 0.1   # above the 29 degrees
    assert _view(0.0).seen_m(np.array([0.0, 0.0, 1.0]), _heading(0.0)) >= 10.0      # no return: nothing within range
    assert SeenView.nothing().seen_m(np.zeros(3), _heading(0.0)) == 0.0


def test_the_recent_frames_together_see_beside_where_the_vehicle_is_now() -> None:
    """Flying east with nothing in view: the frame from 1 m back covers the space beside the vehicle now (its
    87 degrees reach about 0.95 m to either side there), the newest frame alone covers none of it."""
    here, north = np.array([1.0, 0.0, 1.0]), _heading(math.pi / 2)
    space = SeenSpace(memory_s=1.0, every_s=0.25)
    for k in range(11):                                      # 0.1 s apart, 0.1 m apart
        space.add(0.1 * k, _view(0.0, pos=(0.1 * k, 0.0, 1.0)))
    newest = _view(0.0, pos=(1.0, 0.0, 1.0))
    assert newest.seen_m(here, north) <= 0.1
    assert 0.85 <= space.seen_m(here, north) <= 1.0          # the frame from x = 0: tan(43.5 deg) x 0.9 m
    assert space.seen_m(here, _heading(-math.pi / 2)) == pytest.approx(space.seen_m(here, north), abs=0.06)
    assert len(space.views) <= 1.0 / 0.25 + 1
    alone = SeenSpace(memory_s=0.0)
    for k in range(11):
        alone.add(0.1 * k, _view(0.0, pos=(0.1 * k, 0.0, 1.0)))
    assert alone.seen_m(here, north) == newest.seen_m(here, north)
    space.add(2.5, newest)                                   # 1.5 s later: the older frames are forgotten
    assert space.views == [newest] and space.seen_m(here, north) <= 0.1
    assert SeenSpace().seen_m(here, north) == 0.0            # no frame yet: nothing seen


def test_a_command_into_unseen_space_is_slowed_to_the_stop_speed() -> None:
    guard = ClearanceGuard(RADIUS_M, MARGIN_M, ground=False)
    view = _view(0.0, 2.0)                                   # looking east at a wall 2 m away
    north = np.array([0.0, 1.5, 0.0])                        # outside the view: no room at all
    g = guard.check(0.0, _at_rest(), NONE, None, north, RESP, TICK_S, view)
    assert g.cut and g.pos_m is None and np.allclose(g.vel_mps, 0.0)
    guard.reset()
    east = np.array([3.0, 0.0, 0.0])                         # seen, but only 2 m of it: the stop speed for 1.7 m
    g = guard.check(0.0, _at_rest(), NONE, None, east, RESP, TICK_S, view)
    top = _cap(view, _heading(0.0))
    assert g.cut and 0.5 < top < 3.0
    assert g.vel_mps is not None and g.vel_mps[0] == pytest.approx(top) and np.allclose(g.vel_mps[1:], 0.0)


def test_a_command_within_the_seen_view_is_unchanged() -> None:
    guard = ClearanceGuard(RADIUS_M, MARGIN_M, ground=False)
    pos, vel = np.array([1.0, 0.2, 1.0]), np.array([1.0, 0.3, 0.0])
    g = guard.check(0.0, _at_rest(), NONE, pos, vel, RESP, TICK_S, _view(0.0))
    assert not g.cut and g.pos_m is pos and g.vel_mps is vel


@settings(max_examples=200, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(-0.6, 0.6), st.floats(0.0, 4.0),
       st.floats(0.3, 10.0), st.integers(0, 3), st.integers(0, 2**31 - 1))
@example(1.6405968478756705, 1.6405968478756705, 0.0, 3.0, 3.0, 0, 46593)    # out / s and the command 1e-16 apart
def test_no_command_goes_faster_into_unseen_space_than_the_seen_range_stops(
        cam_yaw: float, cmd_yaw: float, cmd_elev: float, speed: float, wall_m: float, n_obstacles: int,
        seed: int) -> None:
    """Whatever the camera's heading, the command and the obstacles about, what goes out is no faster along its
    own direction than the stop speed for the space seen that way."""
    rng = np.random.default_rng(seed)
    depth = np.where(rng.uniform(size=(INTR.height_px, INTR.width_px)) < 0.2, 0.0,
                     rng.uniform(0.3, 1.0, (INTR.height_px, INTR.width_px)) * wall_m)
    view = _view(cam_yaw, depth)
    pos = rng.uniform([-2, -2, 0.5], [2, 2, 2], (n_obstacles, 3))
    obstacles = Obstacles(pos, np.zeros((n_obstacles, 3)), rng.uniform(0.1, 0.5, n_obstacles),
                          np.full(n_obstacles, 1.5))
    guard = ClearanceGuard(RADIUS_M, MARGIN_M, ground=False)
    cmd = speed * _heading(cmd_yaw, cmd_elev)
    g = guard.check(0.0, _at_rest(), obstacles, None, cmd, RESP, TICK_S, view)
    out = g.demanded_mps
    s = float(np.linalg.norm(out))
    if s > 1e-9:
        # along the guard's own direction: where it kept the command's, that is cmd / |cmd| as the guard divides
        # it (out / s is 1e-16 aside, and a ray grazing a hole's pixel edge sees another depth for that);
        # where it turned the command, out / s to within a sample of the view
        own = cmd / float(np.sqrt(cmd @ cmd))
        d = own if float(np.linalg.norm(out / s - own)) < 1e-9 else out / s
        assert s <= _cap(view, d, RAY_STEP_M) + 1e-6


def test_a_sensor_that_sees_all_around_leaves_the_guard_as_it_was() -> None:
    """No view (a 360-degree scanner): the same command as before, however fast and wherever it goes."""
    a, b = ClearanceGuard(RADIUS_M, MARGIN_M, ground=True), ClearanceGuard(RADIUS_M, MARGIN_M, ground=True)
    rng = np.random.default_rng(3)
    for i in range(50):
        vel = rng.uniform(-2, 2, 3)
        obstacles = Obstacles(rng.uniform(-3, 3, (4, 3)), np.zeros((4, 3)), np.full(4, 0.3), np.full(4, 1.5))
        ga = a.check(i * TICK_S, _at_rest(), obstacles, None, vel, RESP, TICK_S)
        gb = b.check(i * TICK_S, _at_rest(), obstacles, None, vel, RESP, TICK_S, None)
        assert ga.cut == gb.cut and np.array_equal(ga.demanded_mps, gb.demanded_mps)


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(0.0, 1.0))
def test_a_turn_goes_the_short_way_by_at_most_its_limit(yaw: float, target: float, max_turn: float) -> None:
    out = turn_toward(yaw, target, max_turn)
    before, after = abs(wrap_pi(target - yaw)), abs(wrap_pi(target - out))
    assert abs(wrap_pi(out - yaw)) <= max_turn + 1e-9
    assert after <= before + 1e-9
    assert after == pytest.approx(max(before - max_turn, 0.0), abs=1e-9)


def test_look_holds_the_heading_for_a_climb_and_turns_at_the_rate() -> None:
    look = Look(1.0, 0.05)
    assert look.yaw(0.0, 0.5, np.array([0.1, 0.0, 0.99])) == 0.5
    assert look.yaw(0.1, 0.0, np.array([0.0, 1.0, 0.0])) == pytest.approx(0.1)     # 0.1 s at 1 rad/s
    assert look.yaw(10.0, 0.0, np.array([0.0, 1.0, 0.0])) == pytest.approx(0.5)    # a pause: MAX_STEP_S at most
    with pytest.raises(ValueError, match="yaw rate"):
        Look(0.0, 0.05)


# ---- the service: it looks before it goes ------------------------------------------------------------------
def _cfg(tmp_path: Path, **depth: object) -> ServiceConfig:
    return load_service_config(None, vehicle="cam", **{
        # apf-cc named: auto would switch to apf-cc-3d on the first frame; this is the look rule's test
        "log.path": str(tmp_path / "f.jsonl"), "lockstep": True, "goal_m": (6.0, 0.0, 1.0), "planner.name": "apf-cc",
        "telemetry.enabled": True, "perception.depth": DepthInputConfig(enabled=True, stamp_clock="arrival",
                                                                        **depth)})  # type: ignore[arg-type]


def _fly(cfg: ServiceConfig, ticks: int) -> tuple[list[float], list[float]]:
    """A vehicle heading north that follows its heading setpoint exactly, its camera seeing nothing within
    range; the goal lies east. Each tick's yaw setpoint (ENU) and east velocity."""
    svc, link = camera_service(cfg, INTR)
    yaw_enu, yaws, east = math.pi / 2, [], []
    for k in range(1, ticks + 1):
        q = frames.euler_to_quat(0.0, 0.0, frames.yaw_enu_to_ned(yaw_enu))
        link.feed(M.MAVLink_attitude_quaternion_message(k * 20, *q.tolist(), 0, 0, 0))
        svc.view.depth_image(DepthFrame(0.0, "cam", np.zeros((INTR.height_px, INTR.width_px))))
        link.feed(M.MAVLink_local_position_ned_message(k * 20, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
        sp = link.sent_of("SET_POSITION_TARGET_LOCAL_NED")[-1]
        yaw_enu = frames.yaw_ned_to_enu(sp.yaw)
        yaws.append(yaw_enu)
        east.append(0.0 if sp.type_mask & 8 else sp.vy)     # NED y is east
    return yaws, east


def test_the_heading_turns_toward_the_goal_at_the_yaw_rate_before_the_vehicle_goes(tmp_path: Path) -> None:
    rate = load_airframe("ardrone2-indoor").max_yaw_rate_rad_s
    yaws, east = _fly(_cfg(tmp_path), 80)
    steps = np.abs([wrap_pi(b - a) for a, b in itertools.pairwise(yaws)])
    assert steps.max() <= rate * 0.02 + 1e-6 and steps.max() > 0.5 * rate * 0.02
    assert yaws[0] < math.pi / 2 and abs(yaws[-1]) < 0.05                  # from north round to east
    turning = [e for y, e in zip(yaws, east, strict=False) if y > math.radians(60)]
    assert turning and max(turning) < 0.05                                  # east unseen: it does not go yet
    assert east[-1] > 0.2                                                   # looking east, it goes


def test_without_yaw_to_look_the_heading_holds(tmp_path: Path) -> None:
    yaws, _ = _fly(_cfg(tmp_path, yaw_to_look=False), 10)
    assert np.allclose(yaws, math.pi / 2)
