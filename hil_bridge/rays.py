"""Which rays of a scan can hit anything: the rest need no ray test.

A scan's rays leave one origin along unit directions, each between its own near and far distance. A ray
whose segment passes no body's bounding sphere and stays above the ground cannot hit: PyBullet would
report no hit for it, so it is not cast. The 3-D scanner's 2665 rays cost PyBullet about 1.2 us each, and
most of them (the upper half and whatever passes between the obstacles) hit nothing; the test costs a
matrix product over (rays, bodies). The spheres are padded past Bullet's own reach (body.RAY_BOX_PAD_M),
so the rays that are cast are exactly those that could hit, and each one's result is PyBullet's own
(a ray's hit does not depend on the others in its batch): the scan is the same to the bit.

Most of the 3-D scanner's rays that are cast reach only the ground (1225 of 1338 at 1 m in line-of-obstacles):
a ray that meets no body's sphere can be stopped by nothing but the ground plane, so its hit is worked out here
(`ground_fractions`) with Bullet's own arithmetic for a ray against its static plane, which gives PyBullet's
fraction to the bit; only the rays that meet a sphere go to PyBullet.

Where the rays start (`box_exit_m`): outside the vehicle's own broadphase box when nothing else reaches into it
(body.Body.ray_starts), since PyBullet tests a ray that starts in a body's box against that body.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray

# below this many rays in a batch the test costs more than the rays it saves (the 73 rays of the level scan)
MIN_RAYS = 256


def reach(origin: FloatArray, dirs: FloatArray, near_m: FloatArray, far_m: FloatArray, centres_m: FloatArray,
          radii_m: FloatArray, ground_m: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which rays (K,) meet a sphere (centres (N, 3), radii (N,)), and which come within ground_m of the ground
    plane z = 0.

    origin (3,), dirs (K, 3) unit, near_m and far_m (K,): ray k covers origin + dirs[k] * [near_m[k], far_m[k]].
    A sphere is met when the ray's line passes within its radius and the segment reaches within a radius of
    the nearest point's distance along it (conservative: never misses a sphere the segment meets).
    """
    z0 = origin[2] + dirs[:, 2] * near_m
    z1 = origin[2] + dirs[:, 2] * far_m
    low: NDArray[np.bool_] = np.minimum(z0, z1) <= ground_m
    if not len(centres_m):
        return np.zeros(len(dirs), dtype=bool), low
    # (N, K): bodies along rows, rays along the contiguous axis (numpy's fast loops; a (K, N) layout with a
    # reduction over its short axis cost twice as much)
    rel = centres_m - origin                                        # (N, 3)
    dx, dy, dz = np.ascontiguousarray(dirs.T)                       # (K,) each
    along = rel[:, 0:1] * dx + rel[:, 1:2] * dy + rel[:, 2:3] * dz  # (N, K) distance along each ray
    off2 = np.einsum("ij,ij->i", rel, rel)[:, None] - along * along   # squared distance from the line
    r = radii_m[:, None]
    met = (off2 <= r * r) & (along + r >= near_m) & (along - r <= far_m)
    body: NDArray[np.bool_] = np.logical_or.reduce(met, axis=0)
    return body, low


def box_exit_m(origin: FloatArray, dirs: FloatArray, lo_m: Sequence[float], hi_m: Sequence[float]) -> FloatArray:
    """How far rays from `origin` (3,) along `dirs` (K, 3) go before they leave the box lo_m..hi_m (K,), which holds
    the origin: per ray, the nearest of its three faces ahead, an axis the ray does not move along never.

    Axes along rows and rays along the contiguous axis ((3, K)); the divide skips the axes a ray does not move
    along (no division by zero to silence).
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).T)
    hi, lo = np.array(hi_m, dtype=np.float64) - o, np.array(lo_m, dtype=np.float64) - o
    gap = np.where(d > 0, hi[:, None], lo[:, None])
    with np.errstate(over="ignore"):        # a component near the smallest double: that face is inf away
        out: FloatArray = np.divide(gap, d, out=np.full(d.shape, np.inf), where=(d > 0) | (d < 0)).min(axis=0)
    return out


def ground_fractions(start_m: FloatArray, end_m: FloatArray) -> FloatArray:
    """Hit fractions (K,) of segments start -> end (K, 3) against the ground plane z = 0, 1.0 where none: what
    PyBullet's rayTestBatch reports for a ray that meets nothing else (its ground: a GEOM_PLANE at the origin).

    Bullet (double precision, as PyBullet is built) tests a ray against a static plane as two triangles it
    makes for the ray's box: a square about the box's centre projected onto the plane, of half-side the box's
    half-diagonal r (btStaticPlaneShape::processAllTriangles); the triangle's normal is the cross product of
    two edges, here (0, 0, n) with n = ((cx - r) - (cx + r)) ((cy + r) - (cy - r)), and the hit fraction is
    d_a / (d_a - d_b) with d = n z at the two ends, where they differ in sign (btTriangleRaycastCallback). The
    same operations in the same order give the same doubles.
    """
    lo, hi = np.minimum(start_m, end_m), np.maximum(start_m, end_m)
    h = (hi - lo) * 0.5
    r = np.sqrt((h[:, 0] * h[:, 0] + h[:, 1] * h[:, 1]) + h[:, 2] * h[:, 2])   # btVector3::length
    c = (hi + lo) * 0.5
    n = ((c[:, 0] - r) - (c[:, 0] + r)) * ((c[:, 1] + r) - (c[:, 1] - r))
    da, db = n * start_m[:, 2], n * end_m[:, 2]
    crosses = da * db < 0.0
    out: FloatArray = np.ones(len(start_m))
    out[crosses] = da[crosses] / (da[crosses] - db[crosses])
    return out
