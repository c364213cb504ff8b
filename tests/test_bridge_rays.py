"""The 3-D scan's shortcuts: rays that cannot hit are not cast, and the nearest return per sector in one pass;
both give the scan they replace to the bit."""

from __future__ import annotations

import math

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

from companion.vehicle.airframe import load_airframe
from companion.world.scenario import parse_scenario
from hil_bridge import rays
from hil_bridge.physics import Physics
from hil_bridge.sensors import SensorConfig, Sensors

AF = load_airframe()

obstacle = st.fixed_dictionaries({
    "shape": st.sampled_from(["box", "cylinder", "sphere"]),
    "centre_m": st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(0.2, 4)),
    "size_m": st.tuples(st.floats(0.1, 3), st.floats(0.1, 3), st.floats(0.1, 4)),
    "moving": st.booleans(),
})


def _world(obstacles: list[dict], start: tuple[float, float, float], fleet: bool) -> Physics:  # type: ignore[type-arg]
    obs = []
    for i, o in enumerate(obstacles):
        sx, _, sz = o["size_m"]
        ob = {"name": f"o{i}", "shape": o["shape"], "centre_m": list(o["centre_m"]), "size_m": list(o["size_m"]),
              "radius_m": sx / 2, "height_m": sz}
        if o["moving"]:                 # placed on its path by each step, so its box is asked for at every scan
            ob["motion"] = {"kind": "linear", "vel_mps": [3.0, -2.0, 0.0]}
        obs.append(ob)
    sc = parse_scenario({"name": "t", "start_m": list(start), "goal_m": [0, 5, 1], "obstacle": obs}, "t")
    starts = [start, (start[0] + 1.5, start[1] - 0.5, start[2] + 0.3)] if fleet else None
    return Physics(sc, AF, spawn_on_ground=False, starts_m=starts)


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return a is not None and b is not None and a.tobytes() == b.tobytes()


@settings(max_examples=40, deadline=None)
@given(obstacles=st.lists(obstacle, max_size=8), x=st.floats(-3, 3), y=st.floats(-3, 3), z=st.floats(0.15, 5),
       roll=st.floats(-0.6, 0.6), pitch=st.floats(-0.6, 0.6), yaw=st.floats(-math.pi, math.pi),
       stabilised=st.booleans(), fleet=st.booleans(), steps=st.integers(0, 120))
def test_rays_left_out_are_those_that_hit_nothing(obstacles, x, y, z, roll, pitch, yaw, stabilised, fleet,  # type: ignore[no-untyped-def]
                                                  steps) -> None:
    """Whatever the world (shapes, sizes, movers, another vehicle) and the vehicle's pose, casting only the rays
    rays.reach keeps gives every range of the scan (level, down beam, 3-D image and sectors) that casting
    all of them gives, to the bit."""
    import pybullet as pb

    ph = _world(obstacles, (x, y, z), fleet)
    try:
        sensors = Sensors(SensorConfig(scan3d=True, up=True, forward=True, stabilised=stabilised), ph,
                          AF.collision_radius_m)
        sensors.scan(ph.state())                     # a scan before the movers move
        for _ in range(steps):
            ph.advance()
        q = pb.getQuaternionFromEuler([roll, pitch, yaw])
        pb.resetBasePositionAndOrientation(ph.vehicle, [x, y, z], q, physicsClientId=ph.cid)
        state = ph.state()
        kept = sensors.scan(state)
        cast = []
        test = ph.bodies[0].ray_test
        ph.bodies[0].ray_test = lambda o, e: cast.append(len(o)) or test(o, e)   # type: ignore[method-assign]
        old = rays.MIN_RAYS
        rays.MIN_RAYS = 10 ** 9                      # every ray cast
        try:
            full = sensors.scan(state)
        finally:
            rays.MIN_RAYS = old
        for a, b in ((kept.scan_m, full.scan_m), (kept.image3d_m, full.image3d_m),
                     (kept.points3d_frd, full.points3d_frd)):
            assert _same(a, b)
        assert np.array_equal([kept.down_m, kept.up_m, kept.forward_m], [full.down_m, full.up_m, full.forward_m],
                              equal_nan=True)
        assert cast == [len(sensors._max_m)]
    finally:
        ph.close()


def test_rays_up_and_clear_of_everything_are_not_cast() -> None:
    """Over open ground at 2 m the upper half of the 3-D grid and the level scan reach nothing; the lower half
    meets the ground (cast); a ray through a pole's bounding sphere is cast."""
    c = SensorConfig(scan3d=True)
    s = Sensors(c, None, AF.collision_radius_m)      # (geometry only: no world is touched here)
    origin = np.array([0.0, 0.0, 2.0])
    dirs = np.concatenate([s._scan_flu, [[0.0, 0.0, -1.0]], s._grid_flu])
    near = np.full(len(dirs), 0.3)
    far = np.ravel(s._max_m)
    body, low = rays.reach(origin, dirs, near, far, np.zeros((0, 3)), np.zeros(0), 0.1)
    none = body | low
    z_end = origin[2] + dirs[:, 2] * far
    assert np.array_equal(none, z_end <= 0.1)
    assert not none[:c.scan_bins].any() and none[c.scan_bins]
    pole = np.logical_or(*rays.reach(origin, dirs, near, far, np.array([[5.0, 0.0, 2.0]]), np.array([0.5]), 0.1))
    assert pole[0] and not pole[c.scan_bins // 2]          # forward meets it, backward does not
    behind = np.logical_or(*rays.reach(origin, dirs, near, np.full(len(dirs), 3.0), np.array([[5.0, 0.0, 2.0]]),
                                       np.array([0.5]), 0.1))
    assert not behind[0]                                   # the segment ends before the sphere


coord = st.floats(-60, 60, allow_nan=False)


def _exit_per_axis(origin: np.ndarray, dirs: np.ndarray, lo: list[float], hi: list[float]) -> np.ndarray:
    """The box exit one axis at a time, as the bridge first worked it out: per axis, (hi - o) / d moving up,
    (lo - o) / d moving down, inf along an axis the ray does not move on; the running minimum over the axes."""
    ahead = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for j, d in enumerate(np.ascontiguousarray(dirs.T)):
            tj = np.where(d > 0, (hi[j] - origin[j]) / d, np.where(d < 0, (lo[j] - origin[j]) / d, np.inf))
            np.minimum(ahead, tj, out=ahead)
    return ahead


axis = st.one_of(st.floats(-1, 1, allow_nan=False), st.sampled_from([0.0, -0.0, 1e-12, -1e-12]))


@settings(max_examples=200, deadline=None)
@given(o=st.tuples(coord, coord, st.floats(0, 12)), half=st.tuples(*[st.floats(0.0, 3.0)] * 3),
       dirs=st.lists(st.tuples(axis, axis, axis), min_size=1, max_size=80))
def test_box_exit_is_the_per_axis_case_split_to_the_bit(o, half, dirs) -> None:  # type: ignore[no-untyped-def]
    """rays.box_exit_m (where the bridge's rays may start: Body.ray_starts) against the per-axis form it replaced:
    the same doubles, axis-aligned rays (zero components of either sign) and nearly aligned ones included."""
    origin = np.array(o, dtype=np.float64)
    lo = [o[j] - half[j] for j in range(3)]
    hi = [o[j] + half[j] for j in range(3)]
    d = np.array(dirs, dtype=np.float64)
    with np.errstate(over="ignore"):          # (the case split's) a component near the smallest double: inf
        reference = _exit_per_axis(origin, d, lo, hi)
    assert rays.box_exit_m(origin, d, lo, hi).tobytes() == reference.tobytes()


@settings(max_examples=60, deadline=None)
@given(segs=st.lists(st.tuples(coord, coord, st.floats(-2, 12), coord, coord, st.floats(-12, 12)), min_size=1,
                     max_size=64))
def test_a_ray_against_the_ground_alone_gets_pybullets_own_fraction(segs) -> None:  # type: ignore[no-untyped-def]
    """rays.ground_fractions against PyBullet's ray test over a world of nothing but its ground plane: the same
    doubles for every segment (down, up, level, long, short, from below), hits and misses alike."""
    import pybullet as pb

    ph = _world([], (0.0, 0.0, 50.0), False)         # the vehicle far above every segment's reach
    try:
        a = np.array(segs, dtype=np.float64)
        start, end = a[:, :3], a[:, 3:]
        res = pb.rayTestBatch(start, end, physicsClientId=ph.cid)
        assert all(r[0] in (-1, ph.ground) for r in res)
        bullet = np.array([r[2] if r[0] >= 0 else 1.0 for r in res])
        assert rays.ground_fractions(start, end).tobytes() == bullet.tobytes()
    finally:
        ph.close()


def _sector_loop(c: SensorConfig, img: np.ndarray) -> np.ndarray:
    """The nearest return per sector, one sector at a time (the form the sensors used before)."""
    el = np.radians(-90.0 + (np.arange(c.scan3d_el_bins) + 0.5) * 180.0 / c.scan3d_el_bins)
    az = np.radians((np.arange(c.scan3d_az_bins) + 0.5) * 360.0 / c.scan3d_az_bins)
    grid_el, grid_az = np.meshgrid(el, az, indexing="ij")
    valid = np.where(img > 0, img, np.nan)
    el_edges = np.linspace(0, c.scan3d_el_bins, c.scan3d_sectors_el + 1).astype(int)
    az_edges = np.linspace(0, c.scan3d_az_bins, c.scan3d_sectors_az + 1).astype(int)
    out = np.full((c.scan3d_sectors_el * c.scan3d_sectors_az, 3), np.nan)
    for i in range(c.scan3d_sectors_el):
        for j in range(c.scan3d_sectors_az):
            block = valid[el_edges[i]:el_edges[i + 1], az_edges[j]:az_edges[j + 1]]
            if np.isfinite(block).any():
                bi, bj = np.unravel_index(np.nanargmin(block), block.shape)
                e = grid_el[el_edges[i] + bi, az_edges[j] + bj]
                a = grid_az[el_edges[i] + bi, az_edges[j] + bj]
                d = block[bi, bj]
                out[i * c.scan3d_sectors_az + j] = (d * math.cos(e) * math.cos(a), d * math.cos(e) * math.sin(a),
                                                    -d * math.sin(e))
    return out


@settings(max_examples=60, deadline=None)
@given(el_bins=st.integers(2, 12), az_bins=st.integers(4, 16), data=st.data())
def test_sector_nearest_is_the_per_sector_minimum(el_bins: int, az_bins: int, data: st.DataObject) -> None:
    """Any grid and sectoring, any mix of returns, no-returns (NaN), dropped beams (-1) and ties: the same
    points as the per-sector loop, the first of equal nearest returns chosen."""
    sec_el = data.draw(st.integers(1, el_bins))
    sec_az = data.draw(st.integers(1, az_bins))
    c = SensorConfig(scan3d=True, scan3d_el_bins=el_bins, scan3d_az_bins=az_bins, scan3d_sectors_el=sec_el,
                     scan3d_sectors_az=sec_az)
    s = Sensors(c, None, 0.2)
    cells = st.sampled_from([math.nan, -1.0, 0.5, 1.0, 2.0]) | st.floats(0.05, 30)
    img = np.array(data.draw(st.lists(cells, min_size=el_bins * az_bins, max_size=el_bins * az_bins)),
                   dtype=np.float64).reshape(el_bins, az_bins)
    assert s._sector_nearest(img).tobytes() == _sector_loop(c, img).tobytes()


def test_more_sectors_than_bins_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="scan3d_sectors_az"):
        SensorConfig(scan3d_az_bins=6, scan3d_sectors_az=7).validate()
    with pytest.raises(ValueError, match="scan3d_sectors_el"):
        SensorConfig(scan3d_el_bins=2, scan3d_sectors_el=3).validate()
