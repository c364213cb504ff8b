"""The multipoint APF(-CC) planner: formulas, candidates, invariants and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.planning import ParamError, PlannerInputError, make_planner, planner_spec
from companion.planning.candidates import circle_directions, extra_directions, sphere_directions
from tests.conftest import random_case
from tests.reference_apf import reference_scores

PLANNERS = ["apf", "apf-arc", "apf-cc", "apf-cc-3d"]


@pytest.mark.parametrize("name", PLANNERS)
def test_vectorised_scores_match_the_literal_formulas(name: str, rng: np.random.Generator) -> None:
    planner = make_planner(name, overrides={"C": 7.0} if "cc" in name else None)
    prev = None
    for _ in range(60):
        state, obstacles, goal = random_case(rng, int(rng.integers(0, 12)))
        dirs = planner.directions(prev)
        got = planner.scores(state, obstacles, goal, dirs)
        want = reference_scores(planner.spec, state, obstacles, goal, dirs)
        # the candidate x obstacle arrays are float32 (apf.py): offsets keep ~1e-6 m, so 1/d^2 near
        # an obstacle keeps ~1e-4 relative; a cone flipped by rounding would be off by C (>= 7%)
        np.testing.assert_allclose(got, want, rtol=5e-4, atol=1e-6)
        prev = planner.plan(state, obstacles, goal, prev)


def test_candidate_sets() -> None:
    c8 = circle_directions(8)
    assert c8.shape == (8, 3)
    ang = np.arctan2(c8[:, 1], c8[:, 0])
    np.testing.assert_allclose(np.diff(np.unwrap(ang)), math.pi / 4)
    s64 = sphere_directions(64)
    assert s64.shape == (64, 3)
    np.testing.assert_allclose(np.linalg.norm(s64, axis=1), 1.0)
    # evenly spread: mean is near the centre and nearest-neighbour spacing varies little
    assert np.linalg.norm(s64.mean(axis=0)) < 0.02
    cos = s64 @ s64.T - 2 * np.eye(64)
    nearest = np.arccos(np.clip(cos.max(axis=1), -1, 1))
    assert nearest.max() / nearest.min() < 1.6


@given(az=st.floats(-math.pi, math.pi), el=st.floats(-1.4, 1.4))
def test_extra_points_subtend_pi_over_8(az: float, el: float) -> None:
    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    extra3 = extra_directions(d, 3)
    assert extra3.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(extra3, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.arccos(np.clip(extra3 @ d, -1, 1)), math.pi / 8, atol=1e-7)
    flat = np.array([math.cos(az), math.sin(az), 0.0])
    extra2 = extra_directions(flat, 2)
    assert extra2.shape == (2, 3)
    np.testing.assert_allclose(extra2[:, 2], 0.0)
    np.testing.assert_allclose(np.arccos(np.clip(extra2 @ flat, -1, 1)), math.pi / 8, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.floats(1e-3, 1e3), eta=st.floats(1e-3, 1e3),
       s=st.floats(1e-3, 1e3), name=st.sampled_from(PLANNERS))
def test_ratio_invariance_of_the_chosen_candidate(seed: int, k: float, eta: float, s: float,
                                                  name: str) -> None:
    rng = np.random.default_rng(seed)
    state, obstacles, goal = random_case(rng, int(rng.integers(0, 15)))
    a = make_planner(name, overrides={"k": k, "eta": eta})
    b = make_planner(name, overrides={"k": s * k, "eta": s * eta})
    assert a.params.A == b.params.A
    prev = Setpoint(state.pos_m, np.zeros(3), np.array([0.6, 0.8, 0.0]))
    assert a.plan(state, obstacles, goal, prev).index == b.plan(state, obstacles, goal, prev).index


def test_no_obstacles_heads_straight_for_the_goal() -> None:
    p = make_planner("apf")
    sp = p.plan(VehicleState.at([0, 0, 1]), Obstacles(), np.array([0.0, 5.0, 1.0]))
    np.testing.assert_allclose(sp.dir, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sp.pos_m, [0.0, 0.2, 1.0], atol=1e-12)
    np.testing.assert_allclose(sp.vel_mps, sp.dir * p.params.speed_mps)


def test_goal_within_one_step_returns_the_goal() -> None:
    for name in PLANNERS:
        sp = make_planner(name).plan(VehicleState.at([0, 4.9, 1]), Obstacles(), np.array([0.0, 5.0, 1.0]))
        assert sp.arrived
        np.testing.assert_array_equal(sp.pos_m, [0.0, 5.0, 1.0])
        np.testing.assert_array_equal(sp.vel_mps, 0.0)
    exact = make_planner("apf").plan(VehicleState.at([0, 5, 1]), Obstacles(), np.array([0.0, 5.0, 1.0]))
    assert exact.arrived and np.all(np.isfinite(exact.dir))


@pytest.mark.parametrize("name", PLANNERS)
def test_obstacle_at_the_vehicle_centre_gives_a_finite_setpoint(name: str) -> None:
    state = VehicleState.at([0, 0, 1], [0, 0.3, 0])
    obstacles = Obstacles.build([[0, 0, 1]], 0.3, [[0, 0.5, 0]])
    sp = make_planner(name).plan(state, obstacles, np.array([0.0, 5.0, 1.0]))
    assert np.all(np.isfinite(sp.pos_m)) and np.all(np.isfinite(sp.scores))


@pytest.mark.parametrize("field", ["pos", "vel", "goal", "obstacle", "obstacle_vel"])
def test_non_finite_input_raises_a_clear_error(field: str) -> None:
    pos, vel, goal = [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 5.0, 1.0]
    obs, ovel = [[1.0, 2.0, 1.0]], [[0.0, 0.0, 0.0]]
    bad = {"pos": pos, "vel": vel, "goal": goal, "obstacle": obs[0], "obstacle_vel": ovel[0]}[field]
    bad[1] = math.nan
    with pytest.raises(PlannerInputError, match="non-finite"):
        make_planner("apf-cc").plan(VehicleState.at(pos, vel), Obstacles.build(obs, 0.2, ovel), np.array(goal))


def test_collision_cone_penalises_heading_into_a_moving_obstacle() -> None:
    # vehicle flying north at 0.5 m/s, obstacle 3 m north coming south: straight on is in the cone
    state = VehicleState.at([0, 0, 1], [0, 0.5, 0])
    obstacles = Obstacles.build([[0, 3, 1]], 0.2, [[0, -0.5, 0]])
    goal = np.array([0.0, 10.0, 1.0])
    cone = make_planner("apf-cc", "thesis-apf-cc", overrides={"A": 50, "C": 40})       # the thesis's r = 0.2 m
    plain = make_planner("apf-cc", "thesis-apf-cc", overrides={"A": 50, "C": 0})
    dirs = cone.directions(None)
    north = int(np.argmax(dirs[:, 1]))
    diff = cone.scores(state, obstacles, goal, dirs) - plain.scores(state, obstacles, goal, dirs)
    assert diff[north] == pytest.approx(40.0)
    south = int(np.argmin(dirs[:, 1]))
    assert diff[south] == 0.0
    assert cone.plan(state, obstacles, goal).index != north
    assert plain.plan(state, obstacles, goal).index == north


def test_3d_cones_add_mu_once_per_plane() -> None:
    state = VehicleState.at([0, 0, 1], [0, 0.5, 0])
    obstacles = Obstacles.build([[0, 3, 1]], 0.3)
    planner = make_planner("apf-cc-3d", overrides={"C": 10})
    base = make_planner("apf-cc-3d", overrides={"C": 0})
    dirs = np.array([[0.0, 1.0, 0.0], [0.0, math.cos(1.0), math.sin(1.0)], [1.0, 0.0, 0.0]])
    goal = np.array([0.0, 10.0, 1.0])
    diff = planner.scores(state, obstacles, goal, dirs) - base.scores(state, obstacles, goal, dirs)
    np.testing.assert_allclose(diff, [20.0, 10.0, 0.0])  # both cones, horizontal only, neither


def test_ground_discount_lowers_ground_repulsion() -> None:
    state = VehicleState.at([0, 0, 0.5])
    dirs = np.array([[0.0, 0.0, -1.0]])
    goal = np.array([0.0, 5.0, 0.5])
    plain = make_planner("apf-cc-3d", "thesis-apf-cc-3d", overrides={"G_discount": 1.0})   # r = 0.2 m
    discounted = make_planner("apf-cc-3d", "thesis-apf-cc-3d", overrides={"G_discount": 1.5})
    assert discounted.scores(state, Obstacles(), goal, dirs)[0] < plain.scores(state, Obstacles(), goal, dirs)[0]
    planar = make_planner("apf")  # no ground term in the plane
    assert planar.scores(state, Obstacles(), goal, np.array([[0.0, 1.0, 0.0]]))[0] == pytest.approx(
        0.5 * 100 * 4.8**2)


def test_parameters_are_validated_and_named() -> None:
    with pytest.raises(ParamError, match="k or A"):
        planner_spec("apf", overrides={"k": 1.0, "A": 2.0})
    with pytest.raises(ParamError, match="unknown planner parameter"):
        planner_spec("apf", overrides={"gain": 1.0})
    with pytest.raises(ParamError, match="eta"):
        planner_spec("apf", overrides={"eta": -1.0})
    with pytest.raises(ParamError, match="unknown planner"):
        planner_spec("rrt")
    with pytest.raises(ParamError, match="unknown preset"):
        planner_spec("apf", preset="nope")
    spec = planner_spec("apf-cc", overrides={"k": 30.0, "eta": 3.0, "C": 2.0})
    assert spec.params.A == 10.0 and spec.params.k == pytest.approx(30.0) and spec.params.mu == 6.0
    assert planner_spec("apf-cc-3d", preset="thesis-apf-cc-3d-under").params.G_discount == 1.5


def test_a_candidate_on_the_goal_scores_finitely() -> None:
    """|g - r d|^2 is computed expanded; rounding must not take it below zero (NaN after the root)."""
    planner = make_planner("apf-cc", "thesis-apf-cc")      # r = 0.2 m: the goal lies just beyond one step
    state = VehicleState.at([15.261457633663838, -22.61509014004428, 1.0], [0.1, 0.0, 0.0])
    goal = np.array([15.120036277408595, -22.756511496299524, 1.0])
    sp = planner.plan(state, Obstacles.build([[14.0, -21.0, 1.0]], 0.3), goal)
    assert sp.scores is not None and np.all(np.isfinite(sp.scores))


def test_a_bad_obstacle_is_refused_even_with_the_goal_within_one_step() -> None:
    obstacles = Obstacles.build([[1.0, math.nan, 1.0]], 0.2)
    with pytest.raises(PlannerInputError, match="obstacle positions"):
        make_planner("apf").plan(VehicleState.at([0, 4.9, 1]), obstacles, np.array([0.0, 5.0, 1.0]))
