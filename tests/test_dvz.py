"""The deformable virtual zone against closed forms, and the analytic ray casts that feed it."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.perception.dvz import (
    DvzGrid,
    DvzParams,
    deform,
    intrusion,
    occupancy,
    ranges_from_points,
    undeformed,
    zone,
)
from companion.world.raycast_torch import (
    BOX,
    CYLINDER,
    NONE,
    SPHERE,
    Shapes,
    _box,
    _cylinder,
    _sphere,
    cast,
    world_to_heading,
)

GRID = DvzGrid()
DIRS = GRID.directions(torch.float64)


def test_sphere_when_axes_equal_and_no_offset() -> None:
    p = DvzParams(lambda_s2_per_m=0.5, c_min_m=0.7, ratio_yz=1.0, offset=0.0)
    vel = torch.tensor([[1.2, -0.4, 0.3]], dtype=torch.float64)
    d_h = undeformed(vel, DIRS, p)
    c_x = 0.5 * float(vel.norm()) ** 2 + 0.7
    assert torch.allclose(d_h, torch.full_like(d_h, c_x), rtol=1e-12)


def test_thesis_ellipsoid_closed_forms() -> None:
    """Along the axis (1 + o) c_x ahead, (1 - o) c_x behind, k c_x sqrt(1 - o^2) across (o = 2/3, k = sqrt5/3)."""
    p = DvzParams()
    o, k = 2 / 3, math.sqrt(5) / 3
    cx = 0.8
    ray = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]], dtype=torch.float64)
    d_h = undeformed(torch.zeros(1, 3, dtype=torch.float64), ray, p)[0, 0]
    assert d_h.tolist() == pytest.approx([(1 + o) * cx, (1 - o) * cx, k * cx * math.sqrt(1 - o * o),
                                          k * cx * math.sqrt(1 - o * o)], rel=1e-12)
    # every boundary point satisfies the ellipsoid equation of the thesis, centre 2/3 c_x ahead
    vel = torch.tensor([[0.0, 2.0, 0.0]], dtype=torch.float64)
    cx = 0.3 * 4 + 0.8
    pts = undeformed(vel, DIRS, p)[0, ..., None] * DIRS
    along = pts[..., 1] - o * cx
    across2 = pts[..., 0] ** 2 + pts[..., 2] ** 2
    assert torch.allclose(along ** 2 / cx ** 2 + across2 / (k * cx) ** 2, torch.ones(36, 72, dtype=torch.float64))


def test_zero_intrusion_without_obstacles() -> None:
    vel = torch.tensor([[1.0, 0.5, 0.0]], dtype=torch.float64)
    ranges = torch.full((1, 36, 72), math.inf, dtype=torch.float64)
    occ, intr = zone(ranges, None, vel, DIRS, DvzParams(), (9, 18))
    assert float(intr[0]) == 0.0 and float(occ.max()) == 0.0
    d_h = undeformed(vel, DIRS, DvzParams())
    assert float(intrusion(d_h, deform(d_h, ranges), GRID)[0]) == 0.0


def test_intrusion_grows_without_bound_as_an_obstacle_nears() -> None:
    vel = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    vals = []
    for gap in (1.5, 1.0, 0.5, 0.2, 0.05, 0.01, 0.002):
        r = 0.3
        shapes = Shapes(torch.tensor([[SPHERE]]), torch.tensor([[[gap + r, 0.0, 2.0]]], dtype=torch.float64),
                        torch.full((1, 1, 3), r, dtype=torch.float64), torch.zeros(1, 1, 3, dtype=torch.float64))
        ranges = cast(torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64), torch.zeros(1, dtype=torch.float64),
                      torch.zeros(1, dtype=torch.long), shapes, DIRS, torch.tensor([10.0], dtype=torch.float64))
        vals.append(float(zone(ranges.view(1, 36, 72), None, vel, DIRS, DvzParams(), (9, 18))[1][0]))
    assert all(b > a for a, b in itertools.pairwise(vals))
    assert vals[-1] > 100 * vals[1]
    assert vals[0] > 0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 71), st.floats(0.3, 3.0))
def test_zone_rotates_with_the_velocity(shift: int, speed: float) -> None:
    """Turning the velocity by whole cells turns d_h with it: the image rolls along the azimuth."""
    ang = math.radians(5.0 * shift)
    v0 = torch.tensor([[speed, 0.0, 0.0]], dtype=torch.float64)
    v1 = torch.tensor([[speed * math.cos(ang), speed * math.sin(ang), 0.0]], dtype=torch.float64)
    d0, d1 = undeformed(v0, DIRS, DvzParams()), undeformed(v1, DIRS, DvzParams())
    assert torch.allclose(torch.roll(d0, shifts=shift, dims=2), d1, rtol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.2, 1.2), st.floats(0.3, 3.0))
def test_zone_follows_a_three_dimensional_velocity(azimuth: float, elevation: float, speed: float) -> None:
    """The ellipsoid's main axis is the velocity: the longest ray points along it, at c_x (1 + offset)."""
    p = DvzParams()
    v = speed * torch.tensor([[math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                               math.sin(elevation)]], dtype=torch.float64)
    g = DvzGrid(360, 180)
    dirs = g.directions(torch.float64)
    d_h = undeformed(v, dirs, p)[0]
    i = int(torch.argmax(d_h))
    best = dirs.reshape(-1, 3)[i]
    assert float(best @ (v[0] / speed)) > math.cos(math.radians(3.0))     # within a cell or so of the axis
    c_x = p.lambda_s2_per_m * speed * speed + p.c_min_m
    assert float(d_h.max()) == pytest.approx(c_x * (1.0 + p.offset), rel=2e-3)


def test_occupancy_and_points() -> None:
    pts = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.5, 0.0, 0.0]], dtype=torch.float64)
    r = ranges_from_points(pts, GRID)
    assert float(r[17, 0]) == 0.5 or float(r[18, 0]) == 0.5      # nearest of the two ahead, on the equator
    assert float(r[18, 18]) == 2.0 or float(r[17, 18]) == 2.0    # 90 deg left
    assert int(torch.isfinite(r).sum()) == 2
    d_h = torch.full((1, 36, 72), 2.0, dtype=torch.float64)
    d = deform(d_h, torch.full_like(d_h, 0.5))
    assert torch.allclose(occupancy(d_h, d), torch.full_like(d_h, 0.75))


def test_thesis_grid_is_supported() -> None:
    g = DvzGrid(360, 180)
    dirs = g.directions(torch.float32)
    assert dirs.shape == (180, 360, 3)
    occ, intr = zone(torch.full((2, 180, 360), math.inf), torch.tensor([1.0, 0.5]), torch.zeros(2, 3), dirs,
                     DvzParams(), (9, 18))
    assert occ.shape == (2, 9, 18) and float(intr[1]) >= float(intr[0]) >= 0.0


def test_windowed_cast_equals_casting_every_ray() -> None:
    """The broad phase and the per-obstacle windows lose nothing: same image as every ray against every shape."""
    g = torch.Generator().manual_seed(3)
    b, n = 40, 6
    kind = torch.randint(0, 3, (1, n), generator=g)
    kind[0, -1] = NONE
    centre = torch.rand((1, n, 3), generator=g, dtype=torch.float64) * torch.tensor([6.0, 6.0, 2.0]) - \
        torch.tensor([3.0, 3.0, -0.3])
    half = 0.1 + 0.6 * torch.rand((1, n, 3), generator=g, dtype=torch.float64)
    half = torch.where((kind == SPHERE)[..., None], half[..., :1].expand(-1, -1, 3), half)
    shapes = Shapes(kind, centre, half, torch.zeros_like(centre))
    pos = torch.rand((b, 3), generator=g, dtype=torch.float64) * torch.tensor([8.0, 8.0, 2.0]) - \
        torch.tensor([4.0, 4.0, -0.5])
    yaw = torch.rand(b, generator=g, dtype=torch.float64) * 6.0 - 3.0
    got = cast(pos, yaw, torch.zeros(b, dtype=torch.long), shapes, DIRS, torch.full((b,), 100.0, dtype=torch.float64))
    flat = DIRS.reshape(-1, 3)
    want = torch.full_like(got, math.inf)
    for j in range(n):
        k = int(kind[0, j])
        if k == NONE:
            continue
        rel = (centre[0, j] - pos)
        fn = {SPHERE: _sphere, BOX: _box, CYLINDER: _cylinder}[k]
        want = torch.minimum(want, fn(rel, half[0, j].expand(b, 3), yaw, flat[None].expand(b, -1, -1)))
    assert bool(torch.isfinite(want).any())
    assert torch.equal(torch.isinf(got), torch.isinf(want))
    fin = torch.isfinite(want)
    assert torch.allclose(got[fin], want[fin], rtol=1e-9, atol=1e-9)
    # with the broad phase at the DVZ's own extent (varied speeds), the zone each vehicle sees is unchanged:
    # culled obstacles lie beyond every ray's undeformed distance d_h
    vel = torch.rand((b, 3), generator=g, dtype=torch.float64) * 4.0 - 2.0
    reach = DvzParams().max_extent(torch.linalg.vector_norm(vel, dim=-1))
    culled = cast(pos, yaw, torch.zeros(b, dtype=torch.long), shapes, DIRS, reach)
    assert bool((torch.isinf(culled) & torch.isfinite(got)).any())             # the broad phase did cull
    d_h = undeformed(world_to_heading(vel, yaw), DIRS, DvzParams()).reshape(b, -1)
    assert bool((d_h <= reach[:, None] + 1e-9).all())
    assert torch.allclose(torch.minimum(culled, d_h), torch.minimum(got, d_h), rtol=1e-12, atol=1e-12)
