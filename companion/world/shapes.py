"""World geometry shared by the fast harness and hil_bridge: boxes, spheres, cylinders, scripted motion.

Each obstacle has a shape (fixed size) and a motion (centre as a function of time). Distances are
from a point to the true surface (negative inside), vectorised over obstacles, so collisions and the
closest-approach metric use real geometry while the planner sees bounding cylinders.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from companion.core.fields import Checked, Rule, one_of
from companion.core.state import FloatArray


class Shape(Enum):
    BOX = "box"
    SPHERE = "sphere"
    CYLINDER = "cylinder"  # vertical axis


@functools.cache
def _polyline(kind: str, waypoints_m: tuple[tuple[float, float, float], ...]) -> tuple[FloatArray, FloatArray]:
    """A waypoint path's vertices (closed for a loop, walked back for a pingpong) and the distance along it at
    each, (P, 3) and (P,): worked out once per path (the bridge places its movers every step), read-only."""
    pts = np.asarray(waypoints_m, dtype=np.float64)
    if kind == "loop":
        pts = np.vstack([pts, pts[:1]])
    elif kind == "pingpong":
        pts = np.vstack([pts, pts[-2::-1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    pts.flags.writeable = False
    cum.flags.writeable = False
    return pts, cum


WALKS = ("pingpong", "loop")       # the motions that walk their waypoints


@dataclass(frozen=True, slots=True)
class Motion(Checked):
    """Scripted centre path: constant velocity, or back-and-forth / looped waypoints at a speed.

    waypoints_m (W, 3) are offsets added to the start; kind 'linear' uses vel_mps, 'pingpong' walks
    the waypoints forward and back, 'loop' walks them and jumps back to the first.
    """

    WHERE = "motion"
    RULES = (
        Rule("waypoints_m", lambda m: m.kind not in WALKS or len(m.waypoints_m) >= 2,
             "needs at least 2 points for {kind}"),
        Rule("speed_mps", lambda m: m.kind not in WALKS or m.speed_mps > 0, "must be > 0 for {kind}"),
    )

    kind: str = one_of("static", ("static", "linear", "pingpong", "loop"))
    vel_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    waypoints_m: tuple[tuple[float, float, float], ...] = ()
    speed_mps: float = 0.0

    def _polyline(self) -> tuple[FloatArray, FloatArray]:
        return _polyline(self.kind, self.waypoints_m)

    def offset(self, t_s: float) -> FloatArray:
        """Displacement of the centre from its start at time t_s, (3,)."""
        if self.kind == "static":
            return np.zeros(3)
        if self.kind == "linear":
            moved: FloatArray = np.asarray(self.vel_mps) * t_s
            return moved
        pts, cum = self._polyline()
        s = math.fmod(self.speed_mps * t_s, cum[-1]) if cum[-1] > 0 else 0.0
        out: FloatArray = np.stack([np.interp(s, cum, pts[:, j]) for j in range(3)])
        return out

    def offsets(self, t_s: FloatArray) -> FloatArray:
        """`offset` at every time of t_s (T,), (T, 3): the same values, computed at once."""
        t = np.asarray(t_s, dtype=np.float64)
        if self.kind == "static":
            return np.zeros((len(t), 3))
        if self.kind == "linear":
            moved: FloatArray = np.asarray(self.vel_mps)[None, :] * t[:, None]
            return moved
        pts, cum = self._polyline()
        s = np.fmod(self.speed_mps * t, cum[-1]) if cum[-1] > 0 else np.zeros(len(t))
        out: FloatArray = np.stack([np.interp(s, cum, pts[:, j]) for j in range(3)], axis=1)
        return out

    def velocity(self, t_s: float, dt_s: float = 1e-3) -> FloatArray:
        if self.kind == "static":
            return np.zeros(3)
        if self.kind == "linear":
            return np.asarray(self.vel_mps, dtype=np.float64)
        return (self.offset(t_s + dt_s) - self.offset(t_s)) / dt_s


@dataclass(frozen=True, slots=True)
class WorldObstacle:
    """One obstacle: shape, start centre, size (box half-extents; sphere radius; cylinder radius and half-height)."""

    shape: Shape
    centre_m: tuple[float, float, float]
    half_extents_m: tuple[float, float, float]
    motion: Motion = Motion()
    name: str = ""

    @property
    def moving(self) -> bool:
        return self.motion.kind != "static"

    def bounding_cylinder(self) -> tuple[float, float]:
        """(radius, half-height) of the vertical cylinder that bounds the shape (what the planner sees)."""
        hx, hy, hz = self.half_extents_m
        if self.shape is Shape.BOX:
            return math.hypot(hx, hy), hz
        return hx, hz


class World:
    """All obstacles of a scenario as arrays, for vectorised distance queries over time."""

    def __init__(self, obstacles: list[WorldObstacle]) -> None:
        self.obstacles = list(obstacles)
        n = len(self.obstacles)
        self.start_m = np.array([o.centre_m for o in self.obstacles], dtype=np.float64).reshape(n, 3)
        self.half_m = np.array([o.half_extents_m for o in self.obstacles], dtype=np.float64).reshape(n, 3)
        kinds = [o.shape for o in self.obstacles]
        self.is_box = np.array([k is Shape.BOX for k in kinds], dtype=bool)
        self.is_sphere = np.array([k is Shape.SPHERE for k in kinds], dtype=bool)
        self.is_cyl = np.array([k is Shape.CYLINDER for k in kinds], dtype=bool)
        cyl = np.array([o.bounding_cylinder() for o in self.obstacles], dtype=np.float64).reshape(n, 2)
        self.bound_radius_m = cyl[:, 0].copy()
        self.bound_half_height_m = cyl[:, 1].copy()
        self._moving = [i for i, o in enumerate(self.obstacles) if o.moving]
        self._static_vel = np.zeros((n, 3))

    def __len__(self) -> int:
        return len(self.obstacles)

    @property
    def has_moving(self) -> bool:
        return bool(self._moving)

    def centres(self, t_s: float) -> FloatArray:
        """Obstacle centres at time t_s, (N, 3)."""
        if not self._moving:
            return self.start_m
        c: FloatArray = self.start_m.copy()
        for i in self._moving:
            c[i] += self.obstacles[i].motion.offset(t_s)
        return c

    def centres_at(self, t_s: FloatArray) -> FloatArray:
        """Obstacle centres at every time of t_s (T,), (T, N, 3): `centres` at each, computed at once."""
        t = np.asarray(t_s, dtype=np.float64)
        c = np.repeat(self.start_m[None, :, :], len(t), axis=0)
        for i in self._moving:
            c[:, i] += self.obstacles[i].motion.offsets(t)
        return c

    def velocities(self, t_s: float) -> FloatArray:
        if not self._moving:
            return self._static_vel
        v = np.zeros_like(self.start_m)
        for i in self._moving:
            v[i] = self.obstacles[i].motion.velocity(t_s)
        return v

    def surface_distance(self, points_m: FloatArray, centres_m: FloatArray) -> FloatArray:
        """Signed distance from points to each obstacle's true surface; negative inside.

        points_m (..., 3) with centres_m (..., N, 3) broadcast against it: one point (3,) and centres
        (N, 3) give (N,); K points (K, 3) with per-step centres (K, N, 3) give (K, N).
        """
        rel = points_m[..., None, :] - centres_m                   # (..., N, 3)
        out = np.empty(rel.shape[:-1])
        if self.is_box.any():
            q = np.abs(rel[..., self.is_box, :]) - self.half_m[self.is_box]
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
            inside = np.minimum(q.max(axis=-1), 0.0)
            out[..., self.is_box] = outside + inside
        if self.is_sphere.any():
            out[..., self.is_sphere] = (np.linalg.norm(rel[..., self.is_sphere, :], axis=-1)
                                        - self.half_m[self.is_sphere, 0])
        if self.is_cyl.any():
            r = rel[..., self.is_cyl, :]
            h = self.half_m[self.is_cyl]
            dr = np.hypot(r[..., 0], r[..., 1]) - h[:, 0]
            dz = np.abs(r[..., 2]) - h[:, 2]
            out[..., self.is_cyl] = (np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
                                     + np.minimum(np.maximum(dr, dz), 0.0))
        return out

    def pieces(self, max_width_m: float) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
        """The obstacles as a sensor's tracker sees them: a box longer than max_width_m is cut along its
        longer horizontal axis into equal pieces no longer than that, each its own bounding cylinder.

        Returns owner (M,) (the obstacle of each piece), offset (M, 3) from the owner's centre, radius
        (M,) and half-height (M,). One bounding cylinder for a long wall would cover the space beside it
        (a 3.4 m bar's circle reaches 1.7 m out of its 0.2 m face)."""
        owner: list[int] = []
        offset: list[tuple[float, float, float]] = []
        radius: list[float] = []
        hh: list[float] = []
        for i, o in enumerate(self.obstacles):
            hx, hy, hz = o.half_extents_m
            long_x = hx >= hy
            length, width = (2 * hx, hy) if long_x else (2 * hy, hx)
            k = max(1, math.ceil(length / max_width_m - 1e-9)) if o.shape is Shape.BOX else 1
            if k == 1:
                owner.append(i)
                offset.append((0.0, 0.0, 0.0))
                radius.append(float(self.bound_radius_m[i]))
                hh.append(float(self.bound_half_height_m[i]))
                continue
            piece = length / k
            for j in range(k):
                a = -length / 2 + (j + 0.5) * piece
                owner.append(i)
                offset.append((a, 0.0, 0.0) if long_x else (0.0, a, 0.0))
                radius.append(math.hypot(piece / 2, width))
                hh.append(hz)
        return (np.array(owner, dtype=np.intp), np.array(offset, dtype=np.float64).reshape(-1, 3),
                np.array(radius), np.array(hh))
