"""Candidate directions of the multipoint planners (thesis, "MultiPoint APF method" and its 3-D extension).

Planar: 8 equiangular unit vectors in the x-y plane, plus two at +-pi/8 from the previous choice.
3-D: 64 unit vectors spread evenly on the sphere (golden-angle spiral), plus four at pi/8 from the
previous choice (+-pi/8 in azimuth, +-pi/8 in elevation).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from companion.state import FloatArray

EXTRA_ANGLE_RAD = math.pi / 8


@cache
def circle_directions(n: int = 8) -> FloatArray:
    """(n, 3) equiangular unit vectors in the x-y plane, the first along +x."""
    ang = np.arange(n) * (2.0 * math.pi / n)
    out = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1)
    out.setflags(write=False)
    return out


@cache
def sphere_directions(n: int = 64) -> FloatArray:
    """(n, 3) unit vectors spread evenly over the sphere by the golden-angle (Fibonacci) spiral."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    out = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    out.setflags(write=False)
    return out


_C8, _S8 = math.cos(EXTRA_ANGLE_RAD), math.sin(EXTRA_ANGLE_RAD)


def extra_directions(prev_dir: FloatArray, dims: int) -> FloatArray:
    """Extra candidates around the previous choice: (2, 3) planar, (4, 3) in 3-D.

    Planar: prev rotated by +-pi/8 about z. 3-D: +-pi/8 in azimuth (about z) and +-pi/8 in
    elevation (in the vertical plane through prev). Scalar math: this runs every tick.
    """
    x, y, z = float(prev_dir[0]), float(prev_dir[1]), float(prev_dir[2])
    if dims == 2:
        n = math.hypot(x, y)
        x, y = x / n, y / n
        return np.array([[x * _C8 - y * _S8, x * _S8 + y * _C8, 0.0],
                         [x * _C8 + y * _S8, -x * _S8 + y * _C8, 0.0]])
    n = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / n, y / n, z / n
    h = math.hypot(x, y)
    az = math.atan2(y, x) if h > 1e-9 else 0.0
    ca, sa = math.cos(az), math.sin(az)
    up = (h * _S8 + z * _C8)       # sin(el + pi/8) with cos(el) = h, sin(el) = z
    up_h = (h * _C8 - z * _S8)     # cos(el + pi/8)
    dn = (z * _C8 - h * _S8)       # sin(el - pi/8)
    dn_h = (h * _C8 + z * _S8)     # cos(el - pi/8)
    return np.array([
        [x * _C8 - y * _S8, x * _S8 + y * _C8, z],
        [x * _C8 + y * _S8, -x * _S8 + y * _C8, z],
        [up_h * ca, up_h * sa, up],
        [dn_h * ca, dn_h * sa, dn],
    ])
