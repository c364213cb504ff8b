"""Alsaab and Bicker's improved collision cone, built straight from sensed points (an option)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.state import Obstacles, VehicleState
from companion.perception.clusters import cluster_runs, improved_cones
from companion.perception.tracker import TrackerConfig
from companion.planning import make_planner


def test_cone_is_the_outermost_tangents_of_the_grown_points() -> None:
    pts = np.array([[2.0, -0.5, 1.0], [2.0, 0.0, 1.0], [2.0, 0.5, 1.0]])
    starts, _ = cluster_runs(pts, TrackerConfig(gap_m=0.6, max_width_m=2.0))
    assert starts.tolist() == [0]                       # one run: 0.5 m steps, shorter than max width
    assert cluster_runs(pts, TrackerConfig(gap_m=0.6))[0].tolist() == [0, 2]   # cut every 0.8 m
    axis, half = improved_cones(pts, starts, np.array([0.0, 0.0, 1.0]), 0.2)
    d = math.hypot(2.0, 0.5)
    assert axis[0] == pytest.approx(0.0, abs=1e-12)
    assert half[0] == pytest.approx(math.atan2(0.5, 2.0) + math.asin(0.2 / d))


def test_cone_behind_the_vehicle_wraps_around_pi() -> None:
    pts = np.array([[-2.0, 0.1, 1.0], [-2.0, -0.1, 1.0]])
    starts, _ = cluster_runs(pts, TrackerConfig(gap_m=0.6))
    axis, half = improved_cones(pts, starts, np.array([0.0, 0.0, 1.0]), 0.2)
    assert abs(math.remainder(axis[0] - math.pi, 2 * math.pi)) < 1e-9
    assert 0 < half[0] < 0.3


def test_planner_uses_the_given_cone_instead_of_the_circle() -> None:
    state = VehicleState.at([0, 0, 1], [0.5, 0.0, 0.0])
    goal = np.array([10.0, 0.0, 1.0])
    planner = make_planner("apf-cc", overrides={"A": 50, "C": 40})
    base = make_planner("apf-cc", overrides={"A": 50, "C": 0})
    dirs = planner.directions(None)
    east, north = int(np.argmax(dirs[:, 0])), int(np.argmax(dirs[:, 1]))
    circle = Obstacles.build([[3.0, 0.0, 1.0]], 0.3)
    diff = planner.scores(state, circle, goal, dirs) - base.scores(state, circle, goal, dirs)
    assert diff[east] == pytest.approx(40.0) and diff[north] == 0.0
    # the sensed points say the obstacle lies to the north-east in a narrow cone
    cone = Obstacles(circle.pos_m, circle.vel_mps, circle.radius_m, circle.half_height_m,
                     np.array([math.pi / 2]), np.array([0.1]))
    diff = planner.scores(state, cone, goal, dirs) - base.scores(state, cone, goal, dirs)
    assert diff[east] == 0.0 and diff[north] == pytest.approx(40.0)
    # NaN falls back to the circle
    nan = Obstacles(circle.pos_m, circle.vel_mps, circle.radius_m, circle.half_height_m,
                    np.array([np.nan]), np.array([np.nan]))
    diff = planner.scores(state, nan, goal, dirs) - base.scores(state, nan, goal, dirs)
    assert diff[east] == pytest.approx(40.0)
    with pytest.raises(ValueError, match="cone_axis_rad"):
        Obstacles(circle.pos_m, circle.vel_mps, circle.radius_m, circle.half_height_m, np.zeros(2), np.zeros(2))


def test_service_perception_builds_improved_cones_when_asked(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as M

    from companion.config import load_service_config
    from companion.mavlink.fake import FakeLink
    from companion.service import Service

    for improved in (False, True):
        cfg = load_service_config(None, lockstep=True, **{"perception.improved_cone": improved,
                                                          "log.path": str(tmp_path / "f.jsonl")})
        link = FakeLink()
        svc = asyncio.run(Service.create(cfg, link))
        link.feed(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3))
        link.feed(M.MAVLink_local_position_ned_message(20, 0.0, 0.0, -1.0, 0, 0, 0))
        d = [65535] * 72
        d[70], d[71], d[0], d[1], d[2] = 200, 200, 200, 200, 200          # a short wall dead ahead
        link.feed(M.MAVLink_obstacle_distance_message(20_000, 0, d, 5, 10, 4000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD))
        obs = svc.view.tracker.obstacles(svc.now(), 1.0)
        svc.close()
        if improved:
            assert obs.cone_axis_rad is not None and np.all(np.isfinite(obs.cone_axis_rad))
        else:
            assert obs.cone_axis_rad is None
