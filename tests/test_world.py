"""Scenario files, the random-dense generator and obstacle motion."""

from __future__ import annotations

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

from companion.world.scenario import ScenarioError, load_scenario, parse_scenario, scenario_names
from companion.world.shapes import Motion

NINE = ["single-static", "head-on", "line-of-obstacles", "moving-head-on", "gap-1m", "behind-goal",
        "over-line-3d", "under-tall-3d", "random-dense"]


def test_the_nine_design_scenarios_ship_and_load() -> None:
    assert set(NINE) <= set(scenario_names())
    for name in NINE:
        sc = load_scenario(name)
        assert sc.name == name and len(sc.obstacles) > 0
        world = sc.world()
        d0 = world.surface_distance(sc.start, world.centres(0.0))
        assert d0.min() > 0.3, f"{name} starts too close to an obstacle"
    ss = load_scenario("single-static")
    assert ss.goal_m == (0.0, 5.0, 1.0) and ss.obstacles[0].centre_m[:2] == (-0.5, 2.5)
    assert load_scenario("under-tall-3d").start_m == (0.0, 0.0, 2.0)
    assert load_scenario("over-line-3d").goal_m == (0.0, 5.0, 0.5)
    mover = load_scenario("moving-head-on").world()
    np.testing.assert_allclose(mover.velocities(3.0)[0], [0.0, -0.5, 0.0])


def test_random_dense_is_seeded_and_varied() -> None:
    a, b, c = (load_scenario("random-dense", seed=s) for s in (7, 7, 8))
    assert a.obstacles == b.obstacles
    assert a.obstacles != c.obstacles
    kinds = {o.name.rstrip("0123456789") for s in range(20) for o in load_scenario("random-dense", seed=s).obstacles}
    assert {"low", "raised", "moving"} <= kinds            # over, under and moving cases all occur
    for s in range(20):
        sc = load_scenario("random-dense", seed=s)
        w = sc.world()
        assert w.surface_distance(sc.start, w.centres(0.0)).min() > 0.9
        assert w.surface_distance(sc.goal, w.centres(0.0)).min() > 0.9


def test_motion_kinds() -> None:
    ping = Motion(kind="pingpong", waypoints_m=((0, 0, 0), (2, 0, 0)), speed_mps=1.0)
    np.testing.assert_allclose(ping.offset(1.0), [1, 0, 0])
    np.testing.assert_allclose(ping.offset(3.0), [1, 0, 0])   # on the way back
    np.testing.assert_allclose(ping.offset(4.0), [0, 0, 0])
    loop = Motion(kind="loop", waypoints_m=((0, 0, 0), (1, 0, 0), (1, 1, 0)), speed_mps=1.0)
    np.testing.assert_allclose(loop.offset(1.5), [1, 0.5, 0])
    lin = Motion(kind="linear", vel_mps=(0, -0.5, 0))
    np.testing.assert_allclose(lin.offset(2.0), [0, -1, 0])


@pytest.mark.parametrize("data,field", [
    ({"start_m": [0, 0, 1], "goal_m": [0, 5, 1]}, "name"),
    ({"name": "x", "start_m": [0, 0], "goal_m": [0, 5, 1]}, "start_m"),
    ({"name": "x", "start_m": [0, 0, 1], "goal_m": [0, 5, 1], "dims": 4}, "dims"),
    ({"name": "x", "start_m": [0, 0, 1], "goal_m": [0, 5, 1], "obstacle": [{"shape": "cone"}]}, "shape"),
    ({"name": "x", "start_m": [0, 0, 1], "goal_m": [0, 5, 1],
      "obstacle": [{"shape": "sphere", "centre_m": [0, 1, 1], "radius_m": -1}]}, "radius_m"),
    ({"name": "x", "start_m": [0, 0, 1], "goal_m": [0, 5, 1],
      "obstacle": [{"shape": "box", "centre_m": [0, 1, 1], "size_m": [1, 1, 1],
                    "motion": {"kind": "pingpong", "waypoints_m": [[0, 0, 0]]}}]}, "waypoints"),
    ({"name": "x", "start_m": [0, 0, 1], "goal_m": [0, 5, 1], "generator": "random-dense",
      "random": {"n_statics": 3}}, "n_statics"),
])
def test_bad_scenarios_name_the_field(data: dict[str, object], field: str) -> None:
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(data, "test.toml")


def test_unknown_scenario_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match="single-static"):
        load_scenario("no-such-scenario")


@settings(max_examples=40, deadline=None)
@given(times=st.lists(st.floats(0.0, 600.0, allow_nan=False), min_size=1, max_size=30),
       name=st.sampled_from(["forest-fast", "moving-head-on", "line-of-obstacles"]), seed=st.integers(0, 20))
def test_centres_at_many_times_are_the_centres_at_each_to_the_bit(times: list[float], name: str, seed: int) -> None:
    """The SITL metrics place every mover at every ground-truth row at once (World.centres_at): the same
    values, bit for bit, as asking the world row by row, whatever the path (linear, pingpong, loop)."""
    world = load_scenario(name, seed).world()
    t = np.array(times)
    at_once = world.centres_at(t)
    one_by_one = np.stack([world.centres(float(x)) for x in t])
    assert at_once.shape == (len(t), len(world), 3)
    assert np.array_equal(at_once, one_by_one)


def test_a_path_is_worked_out_once_and_cannot_be_changed_through_a_motion() -> None:
    m = Motion("pingpong", waypoints_m=((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (2.0, 1.0, 0.0)), speed_mps=1.0)
    pts, cum = m._polyline()
    assert m._polyline()[0] is pts                     # cached: the bridge places its movers every step
    assert cum.tolist() == [0.0, 2.0, 3.0, 4.0, 6.0]   # out 3 m and back
    with pytest.raises(ValueError):
        pts[0, 0] = 5.0
    assert np.allclose(m.offset(3.5), [2.0, 0.5, 0.0]) and np.allclose(m.offsets(np.array([3.5]))[0], m.offset(3.5))
