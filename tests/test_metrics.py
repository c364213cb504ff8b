"""Metrics on hand-made trajectories with known answers (design.md section 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.eval.metrics import compute_metrics, curvature_series, mean_curvature, path_length, rotor_curvature
from companion.world.shapes import Shape, World, WorldObstacle


def test_straight_line_has_zero_curvature() -> None:
    t = np.linspace(0, 1, 241)
    line = np.column_stack([0.3 * t, 2.0 * t, 1.0 + 0 * t])
    assert mean_curvature(line) == pytest.approx(0.0, abs=1e-15)
    assert path_length(line) == pytest.approx(math.hypot(0.3, 2.0))


@pytest.mark.parametrize("radius,steps", [(1.0, 240), (2.5, 1000)])
def test_circle_curvature_matches_the_closed_form(radius: float, steps: int) -> None:
    ang = np.linspace(0, 2 * math.pi, steps + 1)
    circle = radius * np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    step = 2 * math.pi / steps
    # 1/2 x_{t-1} - x_t + 1/2 x_{t+1} points at the centre with length R (1 - cos step)
    expected = 0.5 * radius * (1 - math.cos(step))
    np.testing.assert_allclose(curvature_series(circle), expected, rtol=1e-9)
    assert path_length(circle) == pytest.approx(2 * radius * steps * math.sin(step / 2))


def test_rotor_curvature_is_per_rotor_max_on_speed_squared() -> None:
    w = np.ones((10, 4)) * 100.0
    w[5, 2] = 110.0                     # a spike on rotor 2: C = 1/2 |100^2 - 110^2| at t = 5
    rc = rotor_curvature(w)
    assert rc[0] == rc[1] == rc[3] == 0.0
    assert rc[2] == pytest.approx(0.5 * (110.0**2 - 100.0**2))


def test_closest_approach_against_known_geometry() -> None:
    world = World([
        WorldObstacle(Shape.BOX, (0.0, 3.0, 1.0), (0.5, 0.25, 1.0)),
        WorldObstacle(Shape.SPHERE, (3.0, 0.0, 1.0), (0.4, 0.4, 0.4)),
        WorldObstacle(Shape.CYLINDER, (-3.0, 0.0, 1.5), (0.3, 0.3, 1.5)),
    ])
    c = world.centres(0.0)
    np.testing.assert_allclose(world.surface_distance(np.array([0.0, 0.0, 1.0]), c), [2.75, 2.6, 2.7])
    np.testing.assert_allclose(world.surface_distance(np.array([0.0, 3.0, 1.0]), c)[0], -0.25)  # inside box
    np.testing.assert_allclose(world.surface_distance(np.array([-3.0, 0.0, 4.0]), c)[2], 1.0)    # above pole
    # a pass along x = 1.5 at y = 3: nearest the box corner region, 1.0 m from its +x face
    ys = np.linspace(0, 6, 601)
    path = np.column_stack([np.full_like(ys, 1.5), ys, np.ones_like(ys)])
    clear = world.surface_distance(path, np.broadcast_to(c, (len(ys), 3, 3))).min(axis=1)
    m = compute_metrics(ys, path, clear, reached=True, collided=False, compute_us=np.array([1.0, 3.0]))
    assert m.closest_approach_m == pytest.approx(1.0)
    assert m.path_time_s == 6.0 and m.lifetime_s is None
    assert m.compute_us_mean == 2.0 and m.rotor_curvature is None
