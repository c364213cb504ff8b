"""The planner core's scratch arrays (apf_core.Work): reuse, threads, pickling and refused input."""

from __future__ import annotations

import math
import pickle
import sys
import threading

import numpy as np
import pytest

from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.planning import MultipointAPF, Planner, PlannerInputError, apf, make_planner
from tests.conftest import random_case
from tests.reference_apf import reference_scores

PLANNERS = ["apf", "apf-arc", "apf-cc", "apf-cc-3d"]


Case = tuple[VehicleState, Obstacles, np.ndarray]


def _flight(planner: Planner, cases: list[Case]) -> list[Setpoint]:
    """Setpoints for a chain of cases, each tick passing the previous setpoint (as the service does)."""
    prev: Setpoint | None = None
    out = []
    for state, obstacles, goal in cases:
        prev = planner.plan(state, obstacles, goal, prev)
        out.append(prev)
    return out


@pytest.mark.parametrize("name", PLANNERS)
def test_obstacle_counts_changing_every_tick_reuse_scratch_correctly(name: str, rng: np.random.Generator,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """More distinct obstacle counts than the per-thread cache holds, revisited: every score matches the
    literal formulas, so no scratch array is stale or sized for another count."""
    monkeypatch.setattr(apf, "_WORKS_PER_THREAD", 8)
    planner = make_planner(name, overrides={"C": 7.0} if "cc" in name else None)
    assert isinstance(planner, MultipointAPF)
    counts = [int(c) for c in rng.permutation(np.r_[0:24, 0:24, 3, 3, 3])]
    for n in counts:
        state, obstacles, goal = random_case(rng, n)
        dirs = planner.directions(None)
        np.testing.assert_allclose(planner.scores(state, obstacles, goal, dirs),
                                   reference_scores(planner.spec, state, obstacles, goal, dirs), rtol=5e-4, atol=1e-6)


@pytest.mark.parametrize("name", PLANNERS)
def test_a_setpoint_is_not_overwritten_by_the_next_tick(name: str, rng: np.random.Generator) -> None:
    planner = make_planner(name)
    cases = [random_case(rng, 6) for _ in range(2)]
    first = planner.plan(*cases[0])
    kept = (first.pos_m.copy(), first.vel_mps.copy(), first.dir.copy(), first.scores.copy())  # type: ignore[union-attr]
    planner.plan(*cases[1], first)
    for before, now in zip(kept, (first.pos_m, first.vel_mps, first.dir, first.scores), strict=True):
        np.testing.assert_array_equal(before, now)


@pytest.mark.parametrize("name", ["apf-arc", "apf-cc-3d"])
def test_one_planner_shared_by_threads_gives_what_it_gives_alone(name: str, rng: np.random.Generator) -> None:
    planner = make_planner(name)
    flights = [[random_case(rng, int(rng.integers(0, 9))) for _ in range(150)] for _ in range(3)]
    alone = [_flight(planner, f) for f in flights]
    start = threading.Barrier(len(flights))
    shared: list[list[Setpoint]] = [[] for _ in flights]

    def run(k: int) -> None:
        start.wait()
        shared[k] = _flight(planner, flights[k])

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(flights))]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)                 # switch threads often, mid-tick
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(interval)
    for a_flight, s_flight in zip(alone, shared, strict=True):
        assert [sp.index for sp in a_flight] == [sp.index for sp in s_flight]
        for a, s in zip(a_flight, s_flight, strict=True):
            np.testing.assert_array_equal(a.scores, s.scores)


def test_a_planner_pickles_and_plans_the_same() -> None:
    planner = make_planner("apf-cc-3d", "thesis-apf-cc-3d")
    state, obstacles, goal = random_case(np.random.default_rng(3), 5)
    sp = planner.plan(state, obstacles, goal)
    copy = pickle.loads(pickle.dumps(planner))
    assert copy == planner
    again = copy.plan(state, obstacles, goal)
    assert again.index == sp.index
    np.testing.assert_array_equal(again.scores, sp.scores)


@pytest.mark.parametrize("name", PLANNERS)
@pytest.mark.parametrize("field", ["obstacle", "obstacle_vel", "radius", "half_height"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_every_planner_refuses_non_finite_obstacles(name: str, field: str, value: float) -> None:
    pos, vel = np.array([[1.0, 2.0, 1.0], [3.0, 1.0, 1.0]]), np.zeros((2, 3))
    rad, hh = np.array([0.2, 0.3]), np.array([0.2, 0.3])
    target = {"obstacle": pos, "obstacle_vel": vel, "radius": rad, "half_height": hh}[field]
    target.reshape(-1)[1] = value
    with pytest.raises(PlannerInputError, match="non-finite"):
        make_planner(name).plan(VehicleState.at([0, 0, 1]), Obstacles(pos, vel, rad, hh), np.array([0.0, 5.0, 1.0]))


@pytest.mark.parametrize("name", PLANNERS)
def test_an_obstacle_beyond_float32_is_refused_with_a_clear_error(name: str) -> None:
    obstacles = Obstacles.build([[1e39, 2.0, 1.0]], 0.2)
    with pytest.raises(PlannerInputError, match="overflows its float32"):
        make_planner(name).plan(VehicleState.at([0, 0, 1]), obstacles, np.array([0.0, 5.0, 1.0]))


@pytest.mark.parametrize(("sets", "budget"), [(8, 1 << 30), (1000, 1 << 20)])
def test_scratch_in_use_survives_many_other_obstacle_counts(sets: int, budget: int,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The per-thread cache drops the least recently used sets, by count or by memory, never the one
    planned with every tick, and holds no more memory than its budget (beyond that one set)."""
    monkeypatch.setattr(apf, "_WORKS_PER_THREAD", sets)
    monkeypatch.setattr(apf, "_SCRATCH_BYTES", budget)
    planner = make_planner("apf-cc-3d")
    assert isinstance(planner, MultipointAPF)
    kept = planner._work(50, 2, 68)
    for n in range(51, 251, 3):
        planner._work(n, 2, 68)
        assert planner._work(50, 2, 68) is kept
        works = planner._tls.works
        assert len(works) <= sets and planner._tls.nbytes == sum(w.nbytes for w in works.values())
        assert len(works) == 2 or planner._tls.nbytes <= budget
    assert planner._work(60, 2, 68) is not planner._work(60, 2, 64)


@pytest.mark.parametrize("name", ["apf-cc", "apf-cc-3d"])
def test_a_speed_that_overflows_the_cone_rows_is_refused_not_scored_nan(name: str) -> None:
    state = VehicleState.at([0, 0, 1], [1e36, 0, 0])
    with pytest.raises(PlannerInputError, match="overflows its float32"):
        # the goal beyond the obstacle, so its cone counts under apf-cc-3d's cone cut too
        make_planner(name).plan(state, Obstacles.build([[30.0, 0.5, 1.0]], 0.2), np.array([35.0, 3.0, 1.0]))


def test_misshapen_vehicle_or_goal_is_a_planner_input_error() -> None:
    planner = make_planner("apf")
    with pytest.raises(PlannerInputError, match="3 values each"):
        planner.plan(VehicleState(np.zeros(2), np.zeros(3)), Obstacles(), np.array([0.0, 5.0, 1.0]))
    with pytest.raises(PlannerInputError, match="3 values each"):
        planner.plan(VehicleState.at([0, 0, 1]), Obstacles(), np.array([0.0, 5.0]))


def test_scores_refuses_a_nan_goal() -> None:
    planner = make_planner("apf-cc")
    assert isinstance(planner, MultipointAPF)
    dirs = planner.directions(None)
    with pytest.raises(PlannerInputError, match="goal"):
        planner.scores(VehicleState.at([0, 0, 1]), Obstacles(), np.array([0.0, math.nan, 1.0]), dirs)
