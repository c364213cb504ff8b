"""One world, two forms: the numpy World and the torch Shapes see the same ranges and distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.perception.dvz import DvzGrid
from companion.world.raycast import ray_ranges
from companion.world.raycast_torch import NONE, Shapes, cast, surface_distance
from companion.world.shapes import Motion, Shape, World, WorldObstacle

GRID = DvzGrid(24, 12)
DIRS = GRID.directions(torch.float64)

coord = st.floats(-4.0, 4.0, allow_nan=False)
size = st.floats(0.05, 1.5, allow_nan=False)


@st.composite
def obstacles(draw: st.DrawFn) -> WorldObstacle:
    shape = draw(st.sampled_from(list(Shape)))
    centre = (draw(coord), draw(coord), draw(st.floats(0.0, 3.0)))
    a, b, c = draw(size), draw(size), draw(size)
    half = {Shape.BOX: (a, b, c), Shape.SPHERE: (a, a, a), Shape.CYLINDER: (a, a, c)}[shape]
    vel = draw(st.sampled_from([(0.0, 0.0, 0.0), (0.3, -0.2, 0.0)]))
    return WorldObstacle(shape, centre, half, Motion(kind="linear", vel_mps=vel) if any(vel) else Motion())


worlds = st.lists(obstacles(), min_size=1, max_size=5)
positions = st.tuples(coord, coord, st.floats(0.2, 3.0))
headings = st.floats(-math.pi, math.pi)


def _world_dirs(yaw: float) -> np.ndarray:
    """The grid's heading-frame rays turned into the world frame by yaw."""
    d = DIRS.reshape(-1, 3).numpy()
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]])


@settings(max_examples=60, deadline=None)
@given(worlds, positions, headings, st.sampled_from([0.0, 1.5]))
def test_numpy_and_torch_ray_casts_agree(obs: list[WorldObstacle], pos: tuple[float, float, float], yaw: float,
                                         t_s: float) -> None:
    world = World(obs)
    p = np.array(pos)
    d_surf = world.surface_distance(p, world.centres(t_s))
    assume(bool(np.all(np.abs(d_surf) > 1e-3)))           # not on a surface, where a graze may go either way
    expected = ray_ranges(world, p, _world_dirs(yaw), t_s)
    shapes = Shapes.of([obs]).moved(t_s)
    got = cast(torch.tensor([pos], dtype=torch.float64), torch.tensor([yaw], dtype=torch.float64),
               torch.zeros(1, dtype=torch.long), shapes, DIRS, torch.tensor([1e6], dtype=torch.float64))[0].numpy()
    assert np.array_equal(np.isinf(got), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(worlds, st.lists(positions, min_size=1, max_size=4))
def test_numpy_and_torch_surface_distances_agree(obs: list[WorldObstacle],
                                                 pos: list[tuple[float, float, float]]) -> None:
    world = World(obs)
    p = np.array(pos)
    expected = world.surface_distance(p, world.centres(0.0))
    got = surface_distance(torch.tensor(p), torch.zeros(len(pos), dtype=torch.long), Shapes.of([obs]))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.lists(worlds, min_size=1, max_size=3), st.integers(0, 6))
def test_shapes_hold_the_world_description(batch: list[list[WorldObstacle]], slots: int) -> None:
    shapes = Shapes.of(batch, slots)
    assert shapes.kind.shape == (len(batch), max(slots, *(len(w) for w in batch)))
    for e, obs in enumerate(batch):
        back = shapes.obstacles(e)
        assert [(o.shape, o.centre_m, o.half_extents_m, o.motion) for o in back] == \
            [(o.shape, o.centre_m, o.half_extents_m, o.motion) for o in obs]
        assert int((shapes.kind[e] != NONE).sum()) == len(obs)


def test_scripted_paths_have_no_tensor_form() -> None:
    mover = WorldObstacle(Shape.SPHERE, (0.0, 0.0, 1.0), (0.2, 0.2, 0.2),
                          Motion(kind="pingpong", waypoints_m=((0, 0, 0), (1, 0, 0)), speed_mps=0.5), "p")
    with pytest.raises(ValueError, match="pingpong motion has no tensor form"):
        Shapes.of([[mover]])


def test_a_ray_from_inside_has_range_zero_and_an_empty_world_none() -> None:
    inside = World([WorldObstacle(Shape.BOX, (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))])
    dirs = _world_dirs(0.3)
    assert np.all(ray_ranges(inside, np.array([0.2, -0.1, 1.0]), dirs) == 0.0)
    assert np.all(np.isinf(ray_ranges(World([]), np.zeros(3), dirs)))


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 50), st.floats(0.0, 20.0), positions, headings)
def test_a_random_dense_world_casts_alike_in_both_forms_at_any_time(seed: int, t_s: float,
                                                                    pos: tuple[float, float, float],
                                                                    yaw: float) -> None:
    """The harness's generated world (pingpong movers included) as tensors at a time: same ranges."""
    from companion.world.scenario import load_scenario

    sc = load_scenario("random-dense", seed=seed)
    world = sc.world()
    p = np.array(pos)
    assume(bool(np.all(np.abs(world.surface_distance(p, world.centres(t_s))) > 1e-3)))
    shapes = Shapes.of([sc.obstacles], t_s=t_s)
    assert torch.allclose(shapes.centre[0], torch.tensor(world.centres(t_s)))
    assert torch.allclose(shapes.vel[0], torch.tensor(world.velocities(t_s)))
    got = cast(torch.tensor([pos], dtype=torch.float64), torch.tensor([yaw], dtype=torch.float64),
               torch.zeros(1, dtype=torch.long), shapes, DIRS, torch.tensor([1e6], dtype=torch.float64))[0].numpy()
    expected = ray_ranges(world, p, _world_dirs(yaw), t_s)
    # a sparse world can fall between the grid's rays from far off: such a draw compares nothing
    assume(bool(np.isfinite(expected).any()))
    assert np.array_equal(np.isinf(got), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-9, atol=1e-9)
