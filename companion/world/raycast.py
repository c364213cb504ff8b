"""Ray casts against a numpy `World`'s true shapes: the range along each ray to the nearest surface.

The numpy form of `companion.world.raycast_torch.cast` (tests/test_raycast.py holds them equal over
random worlds, positions and headings) for one origin and any rays in the world frame, without
torch: a range finder over a scenario's world. Boxes are axis-aligned, cylinders vertical; a ray
that starts inside a shape has range 0; inf: no hit. The ground is not cast (as in the torch form).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from companion.core.state import FloatArray
from companion.world.shapes import World

_TINY = 1e-12                   # a direction component below this is taken as this (no division by zero)


def _nonzero(d: FloatArray) -> FloatArray:
    out: FloatArray = np.where(np.abs(d) < _TINY, _TINY, d)
    return out


def _slab(o: FloatArray, d: FloatArray, h: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Entry and exit distances (R, N) through |o + t d| <= h along one axis (o, h (N,); d (R,))."""
    inv = 1.0 / _nonzero(d)[:, None]
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _first(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """The first hit of a ray inside [lo, hi] from t = 0 on (0 when it starts inside), inf if none."""
    start = np.maximum(lo, 0.0)
    out: FloatArray = np.where(hi >= start, start, np.inf)
    return out


def _sphere(o: FloatArray, h: FloatArray, d: FloatArray) -> FloatArray:
    r = h[:, 0]
    b = d @ o.T                                                     # (R, N): d . (origin - centre)
    c = (o * o).sum(-1) - r * r                                     # (N,) < 0: inside
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t >= 0)
    out: FloatArray = np.where(c < 0, 0.0, np.where(hit, t, np.inf))
    return out


def _box(o: FloatArray, h: FloatArray, d: FloatArray) -> FloatArray:
    lo = np.full((d.shape[0], o.shape[0]), -np.inf)
    hi = np.full_like(lo, np.inf)
    for axis in range(3):
        a, b = _slab(o[:, axis], d[:, axis], h[:, axis])
        lo, hi = np.maximum(lo, a), np.minimum(hi, b)
    return _first(lo, hi)


def _cylinder(o: FloatArray, h: FloatArray, d: FloatArray) -> FloatArray:
    dx, dy = d[:, 0:1], d[:, 1:2]
    a = dx * dx + dy * dy                                           # (R, 1)
    b = o[:, 0] * dx + o[:, 1] * dy                                 # (R, N)
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - h[:, 0] ** 2                  # (N,)
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    vertical = a < _TINY
    a_safe = np.maximum(a, _TINY)
    inside_xy = c < 0
    t_in = np.where(vertical, np.where(inside_xy, -np.inf, np.inf), (-b - sq) / a_safe)
    t_out = np.where(vertical, np.where(inside_xy, np.inf, -np.inf), (-b + sq) / a_safe)
    zl, zh = _slab(o[:, 2], d[:, 2], h[:, 2])
    out = _first(np.maximum(t_in, zl), np.minimum(t_out, zh))
    miss = (disc < 0) & ~vertical
    result: FloatArray = np.where(miss, np.inf, out)
    return result


_CAST: tuple[tuple[str, Callable[[FloatArray, FloatArray, FloatArray], FloatArray]], ...] = (
    ("is_sphere", _sphere), ("is_box", _box), ("is_cyl", _cylinder))   # World's kind mask, its cast


def ray_ranges(world: World, origin_m: FloatArray, dirs: FloatArray, t_s: float = 0.0) -> FloatArray:
    """Range (R,) from origin_m (3,) along unit world-frame rays dirs (R, 3) to the world's shapes at t_s."""
    out = np.full(dirs.shape[0], np.inf)
    if not len(world):
        return out
    o = np.asarray(origin_m, dtype=np.float64) - world.centres(t_s)      # origin relative to each centre
    for mask_name, cast in _CAST:
        mask = getattr(world, mask_name)
        if mask.any():
            out = np.minimum(out, cast(o[mask], world.half_m[mask], dirs).min(axis=1))
    return out
