"""Which rays of a scan can hit anything: the rest need no ray test.

A scan's rays leave one origin along unit directions, each between its own near and far distance. A ray
whose segment passes no body's bounding sphere and stays above the ground cannot hit: PyBullet would
report no hit for it, so it is not cast. The 3-D scanner's 2665 rays cost PyBullet about 1.2 us each, and
most of them (the upper half and whatever passes between the obstacles) hit nothing; the test costs a
matrix product over (rays, bodies). The spheres are padded past Bullet's own reach (physics.RAY_BOX_PAD_M),
so the rays that are cast are exactly those that could hit, and each one's result is PyBullet's own
(a ray's hit does not depend on the others in its batch): the scan is the same to the bit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray

# below this many rays in a batch the test costs more than the rays it saves (the 73 rays of the level scan)
MIN_RAYS = 256


def may_hit(origin: FloatArray, dirs: FloatArray, near_m: FloatArray, far_m: FloatArray, centres_m: FloatArray,
            radii_m: FloatArray, ground_m: float) -> NDArray[np.bool_]:
    """Rays (K,) that may hit a sphere (centres (N, 3), radii (N,)) or the ground plane z = 0 (reached when the
    segment comes within ground_m of it).

    origin (3,), dirs (K, 3) unit, near_m and far_m (K,): ray k covers origin + dirs[k] * [near_m[k], far_m[k]].
    A sphere is met when the ray's line passes within its radius and the segment reaches within a radius of
    the nearest point's distance along it (conservative: never misses a sphere the segment meets).
    """
    z0 = origin[2] + dirs[:, 2] * near_m
    z1 = origin[2] + dirs[:, 2] * far_m
    hit: NDArray[np.bool_] = np.minimum(z0, z1) <= ground_m
    if len(centres_m):
        rel = centres_m - origin                                    # (N, 3)
        along = dirs @ rel.T                                        # (K, N) distance along each ray
        off2 = np.einsum("ij,ij->i", rel, rel)[None, :] - along * along   # squared distance from the line
        r = radii_m[None, :]
        met = (off2 <= r * r) & (along + r >= near_m[:, None]) & (along - r <= far_m[:, None])
        hit |= met.any(axis=1)
    return hit
