"""The scenarios wall-9, u-trap and forest-fast: they load and their geometry is what their names say."""

from __future__ import annotations

import numpy as np
import pytest

from companion.world.scenario import load_scenario, scenario_names
from companion.world.shapes import Shape


def _bounds(sc_name: str) -> np.ndarray:
    """Per obstacle (x_lo, x_hi, y_lo, y_hi, z_lo, z_hi), (N, 6)."""
    sc = load_scenario(sc_name)
    rows = []
    for ob in sc.obstacles:
        c, h = np.array(ob.centre_m), np.array(ob.half_extents_m)
        rows.append(np.column_stack([c - h, c + h]).reshape(-1))
    return np.array(rows)


def test_the_new_scenarios_are_shipped() -> None:
    assert {"wall-9", "u-trap", "forest-fast"} <= set(scenario_names())


def test_wall_9_is_nine_boxes_edge_to_edge_across_the_path() -> None:
    sc = load_scenario("wall-9")
    b = _bounds("wall-9")
    assert len(b) == 9 and all(ob.shape is Shape.BOX and not ob.moving for ob in sc.obstacles)
    b = b[np.argsort(b[:, 0])]
    np.testing.assert_allclose(b[1:, 0], b[:-1, 1], atol=1e-9)             # each touches its neighbour
    assert np.ptp(b[:, 2]) == 0 and np.ptp(b[:, 3]) == 0                    # one row
    assert b[0, 0] < sc.start_m[0] < b[-1, 1]                               # it spans the straight path
    assert sc.start_m[1] < b[0, 2] and b[0, 3] < sc.goal_m[1]              # between start and goal
    assert b[0, 4] <= sc.start_m[2] <= b[0, 5]                              # at flight altitude


def test_u_trap_is_open_toward_the_start_with_the_goal_behind_its_bottom() -> None:
    sc = load_scenario("u-trap")
    by = {ob.name: ob for ob in sc.obstacles}
    assert set(by) == {"bottom", "west-arm", "east-arm"}
    b = dict(zip([ob.name for ob in sc.obstacles], _bounds("u-trap"), strict=True))
    bottom, west, east = b["bottom"], b["west-arm"], b["east-arm"]
    sx, sy, _ = sc.start_m
    gx, gy, _ = sc.goal_m
    assert bottom[0] < sx < bottom[1] and bottom[0] < gx < bottom[1]       # bottom across the straight path
    assert sy < bottom[2] and bottom[3] < gy                                # goal behind it, start before it
    for arm in (west, east):
        assert arm[2] < bottom[2] and arm[3] >= bottom[2]                   # arms reach back from the bottom
        assert arm[2] > sy                                                  # the start is outside the U
    assert west[1] <= bottom[0] + 0.4 + 1e-9 and east[0] >= bottom[1] - 0.4 - 1e-9   # at its two ends
    assert west[1] < sx < east[0]                                           # the opening faces the start


def test_forest_fast_is_random_dense_at_twice_the_density_over_15_m() -> None:
    dense, fast = load_scenario("random-dense"), load_scenario("forest-fast")
    assert np.isclose(np.linalg.norm(fast.goal - fast.start), 15.0)

    def per_m2(sc_name: str) -> float:
        sc = load_scenario(sc_name)
        rnd = sc.extra["random"]
        area = 2 * rnd["half_width_m"] * (np.linalg.norm(sc.goal - sc.start) - 2 * rnd["clear_radius_m"])
        return len(sc.obstacles) / float(area)

    assert per_m2("forest-fast") == pytest.approx(2 * per_m2("random-dense"), rel=0.05)
    assert len(fast.obstacles) > len(dense.obstacles)
    for seed in range(5):                        # every seed starts and ends clear of obstacles
        sc = load_scenario("forest-fast", seed)
        w = sc.world()
        c = w.centres(0.0)
        assert w.surface_distance(sc.start, c).min() > 1.0 - 1e-9
        assert w.surface_distance(sc.goal, c).min() > 1.0 - 1e-9


def test_wall_behind_goal_puts_wall_9s_wall_just_beyond_the_goal() -> None:
    sc = load_scenario("wall-behind-goal")
    b = _bounds("wall-behind-goal")
    assert len(b) == 9 and np.ptp(b[:, 2]) == 0
    assert b[:, 0].min() < sc.goal_m[0] < b[:, 1].max()                    # across the line, beyond the goal
    assert 0.5 < b[0, 2] - sc.goal_m[1] < 1.5 and sc.start_m[1] < sc.goal_m[1]


@pytest.mark.parametrize("planner", ["apf-cc", "apf-cc-3d"])
def test_the_defaults_reach_a_goal_with_a_wall_just_beyond_it(planner: str) -> None:
    """The wall's cones cover every direction to the goal; the default cuts cones at the goal's distance, so the
    vehicle flies straight there instead of being held off (apf-cc's earlier default, cone_cut 0, never arrived)."""
    from companion.eval.evaluate import evaluate

    m = evaluate(planner, "wall-behind-goal").result.metrics
    assert m.reached_goal and not m.collided
    assert m.path_length_m < 6.0                                            # 5 m straight, no detour
