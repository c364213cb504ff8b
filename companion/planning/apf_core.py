"""The candidate x obstacle arithmetic of the multipoint APF-CC planner (apf.py): W @ F and what follows.

Every candidate x obstacle quantity comes from one float32 product M = W @ F, F = [1; d^T] (4, C) the
candidate directions: each row of W (R, 4) is one obstacle's linear form in d_i. Row blocks of
n1 = n + ground rows: R (radius), H (half-height), X, Y, Z (offsets o - x_i, x_i = p + r d_i); then
P n rows L (w.a') and P n rows R (w.a) for the cone tests (P = 1 planar, 2 in 3-D, 0 without cones).
The ground is a last row in each n1 block: radius 0, half-height K and Z = -(v + K), so that
|Z| - H = v = G_discount (z_i - r_robot) + r_robot, the ground's distance grown by r_robot (K > 0
keeps v + K positive).

Cost model (why the code looks the way it does): the work is a fixed number of numpy calls whatever
the number of obstacles, and on arrays this small each call costs its overhead: about 0.7 us when
the operands are contiguous, of one dtype, the same shape or 0-d, passed positionally, and the same
view objects as the call before; twice that or more when numpy has to broadcast, cast, convert a
Python float or check a fresh view for overlap, and a maximum against a scalar is several times
slower per element than against an array. So one thread's W, M and every view of them are built once
per (n, P, C) and reused (`Work`), constants are 0-d or same-shape float32 arrays, and per-obstacle
values (radii, the ground's offsets) ride through the product as rows of their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray, Obstacles

MIN_CLEARANCE_M = 1e-3  # clearances are clipped here so 1/d stays finite inside an obstacle
# float32: a numpy call on these arrays costs about half as much as in float64, and the product
# several times less. Positions within d_rep keep about 1e-6 m (scores agree with the float64 literal
# formulas to about 1e-4 relative); the cone test can only change its answer within about 1e-5 rad
# of a cone's edge.
DT = np.float32
F32Array = NDArray[np.float32]
_A = TypeVar("_A", bound=NDArray[Any])

_abs, _add, _sqrt, _square, _subtract = np.abs, np.add, np.sqrt, np.square, np.subtract
_maximum, _minimum, _multiply, _reciprocal = np.maximum, np.minimum, np.multiply, np.reciprocal
_greater, _less_equal, _matmul, _add_reduce, _dot = np.greater, np.less_equal, np.matmul, np.add.reduce, np.dot


def _f32(value: float) -> F32Array:
    """A read-only 0-d float32 array: as a ufunc operand it keeps numpy on its fast path."""
    out = np.array(value, dtype=DT)
    out.setflags(write=False)
    return out


_ZERO = _f32(0.0)


@dataclass(frozen=True, slots=True)
class CoreParams:
    """The planner parameters the arithmetic needs (hashable: Work objects are cached by them)."""

    r_m: float
    robot_radius_m: float
    d_rep_m: float
    g_discount: float
    c: float
    dims: int
    ground: int
    cone_cut: float = 0.0     # > 0: cones only for obstacles nearer than cone_cut x the goal's distance


@lru_cache(maxsize=64)
def _filled(value: float, cols: int, rows: int) -> F32Array:
    out = np.full((rows, cols), value, dtype=DT)
    out.setflags(write=False)
    return out


def _block(value: float, cols: int, rows: int) -> F32Array:
    """A read-only (rows, cols) float32 array of `value`, cut from a cached block (rows rounded up to 2^k)."""
    return _filled(value, cols, 1 << max(rows - 1, 0).bit_length())[:rows]


@lru_cache(maxsize=64)
def plane_maps(dims: int, lat: int, robot_radius_m: float, d_rep_m: float) -> F32Array:
    """The constant map G (10P + 1, 16 + 2P) from Y = [s rel; rel x v; rel^2; c; c^2; 1] (16 + 2P, N).

    rel is the offset to the obstacle, v its velocity, s the vehicle's speed, c (P, N) its cylinder's
    sizes (radius, and half-height in 3-D). Plane j is x-y (j = 0) or the vertical plane through axis
    `lat` (x = 0 or y = 1) and z; P = 1 planar, 2 in 3-D. The offset's projection a_j on a plane and
    its in-plane perpendicular a_j' (embedded in 3-D) are linear in rel, v . a_j is linear in rel x v,
    and R_j = c_j + r_robot, L_j^2 = |a_j|^2 - R_j^2 and the range margin |rel|^2 - (R_0 + d_rep)^2
    are linear in Y. So G @ Y gives in one product, for each of the 2P vectors (a_0', .., a_P-1', a_0,
    .., a_P-1), four rows [-(v . a), s a_x, s a_y, s a_z] (a cone row of W before its scale); then
    P rows L_j^2, P rows R_j (the scales of those vectors, in their order) and the margin.
    """
    t = np.zeros((3, 4, 3))                  # (offset axis, vector, output axis)
    t[0, 0, 0] = t[1, 0, 1] = 1.0            # a_h = (x, y, 0)
    t[lat, 1, lat] = t[2, 1, 2] = 1.0        # a_v = (lat, z)
    t[1, 2, 0], t[0, 2, 1] = 1.0, -1.0       # a_h' = (y, -x, 0)
    t[2, 3, lat], t[lat, 3, 2] = 1.0, -1.0   # a_v' = (z, -lat) on (lat, z)
    t = t[:, [2, 0], :] if dims == 2 else t[:, [2, 3, 0, 1], :]   # perpendiculars first
    p = t.shape[1] // 2
    c, c2, one = 15, 15 + p, 15 + 2 * p      # columns of Y: c_j, c_j^2, 1
    rr, reach = robot_radius_m, robot_radius_m + d_rep_m
    g = np.zeros((10 * p + 1, 16 + 2 * p))
    for j in range(2 * p):
        g[4 * j, 3:12] = -t[:, j, :].reshape(9)           # -(v . a_j) from (rel x v) flattened (offset, v axis)
        g[4 * j + 1:4 * j + 4, 0:3] = t[:, j, :].T        # s a_j from s rel
    for j in range(p):
        g[9 * p + j, c + j], g[9 * p + j, one] = 1.0, rr  # R_j = c_j + r_robot
        row = g[8 * p + j]                                # L_j^2 = |a_j|^2 - c_j^2 - 2 r_robot c_j - r_robot^2
        row[12:15] = [1.0, 1.0, 0.0] if j == 0 else [float(lat == 0), float(lat == 1), 1.0]
        row[c2 + j], row[c + j], row[one] = -1.0, -2.0 * rr, -rr * rr
    g[10 * p, 12:15] = 1.0                                # |rel|^2 - (c_0 + r_robot + d_rep)^2
    g[10 * p, c2], g[10 * p, c], g[10 * p, one] = -1.0, -2.0 * reach, -reach * reach
    out = g.astype(DT)
    out.setflags(write=False)
    return out


def _view(base: NDArray[Any], view: _A) -> _A:
    """`view`, checked to share base's memory (a reshape that copied would lose every write into it)."""
    if view.size and not np.shares_memory(base, view):
        raise AssertionError("apf_core: a workspace view is a copy")
    return view


class Work:
    """One thread's scratch arrays for n obstacles, P cone planes and C candidates, with their views.

    Not shared between threads (apf.py keeps one set per thread); the planner's results never alias
    them.
    """

    __slots__ = ("big_l", "col", "col_h", "col_r", "cyl", "cyl_p", "d_rep", "floor", "h", "hz", "i_ground_h",
                 "i_ground_z", "inv_d_rep", "lhs", "m", "margin", "n", "n1", "ones", "planes", "rel", "rel_b", "rhs",
                 "rows", "rr", "scale", "scale_b", "seen", "speed", "sums", "sums0", "sums1", "tail", "u",
                 "vel32", "vel_b", "w", "x", "x4", "xc", "xy", "y", "y_c", "y_c2", "y_outer", "y_rel2", "y_srel",
                 "z", "z_rhs", "zero")

    def __init__(self, k: CoreParams, n: int, planes: int, cols: int) -> None:
        self.n, self.planes = n, planes
        n1 = self.n1 = n + k.ground
        pn = planes * n
        rows = 5 * n1 + 2 * pn
        w = self.w = np.zeros((rows, 4), dtype=DT, order="F")
        for ax in range(3):
            w[(2 + ax) * n1:(2 + ax) * n1 + n, ax + 1] = -k.r_m
        if k.ground:
            w[5 * n1 - 1, 3] = -k.g_discount * k.r_m
        self.i_ground_h, self.i_ground_z = 2 * n1 - 1, 5 * n1 - 1
        col = self.col = _view(w, w[:, 0])
        self.ones = np.ones(rows, dtype=DT)
        self.col_r, self.col_h = col[:n], col[n1:n1 + n]
        self.rel = _view(w, col[2 * n1:5 * n1].reshape(3, n1)[:, :n])    # (3, N) vehicle -> obstacle centre
        m = self.m = np.empty((rows, cols), dtype=DT)
        self.cyl, self.xy, self.x, self.h = m[:2 * n1], m[2 * n1:4 * n1], m[2 * n1:3 * n1], m[3 * n1:4 * n1]
        self.z, self.hz, self.z_rhs = m[4 * n1:5 * n1], m[3 * n1:5 * n1], m[4 * n1:5 * n1 + pn]
        self.tail, self.rhs, self.lhs = m[4 * n1:], m[5 * n1:5 * n1 + pn], m[5 * n1 + pn:]
        u = self.u = np.zeros((2 if pn else 1, n1 + 2 * pn), dtype=DT)
        u[0, :n1] = 0.5
        if pn:
            u[1, n1 + pn:] = k.c
        self.sums = np.empty((len(u), cols), dtype=DT)
        self.sums0, self.sums1 = self.sums[0], self.sums[-1]
        self.zero = _block(0.0, cols, 2 * n1)
        self.floor = _block(float(DT(k.robot_radius_m + MIN_CLEARANCE_M)), cols, n1)
        self.d_rep = _block(k.d_rep_m, cols, n1)
        self.rr, self.inv_d_rep = _f32(k.robot_radius_m), _f32(1.0 / k.d_rep_m)
        self.speed = np.zeros((), dtype=DT)
        if not pn:
            return
        self.cyl_p = _view(w, col[:2 * n1].reshape(2, n1)[:planes, :n])
        y = self.y = np.empty((16 + 2 * planes, n), dtype=DT)
        y[-1] = 1.0
        self.y_srel, self.y_rel2, self.y_c, self.y_c2 = y[0:3], y[12:15], y[15:15 + planes], y[15 + planes:-1]
        self.y_outer = _view(y, y[3:12].reshape(3, 3, n))
        self.vel32 = np.empty((3, n), dtype=DT)
        self.rel_b, self.vel_b = self.rel[:, None, :], self.vel32[None, :, :]
        x = self.xc = np.empty((10 * planes + 1, n), dtype=DT)
        self.x4 = _view(x, x[:8 * planes].reshape(2 * planes, 4, n))
        self.scale, self.big_l, self.margin = x[8 * planes:10 * planes], x[8 * planes:9 * planes], x[10 * planes]
        self.scale_b = self.scale[:, None, :]
        self.seen = np.empty(n, dtype=bool)
        self.rows = _view(w, w[5 * n1:, :].reshape(2 * planes, n, 4).transpose(0, 2, 1))

    @property
    def nbytes(self) -> int:
        """Memory held by this set's own arrays."""
        owned = ("w", "m", "ones", "u", "sums", "y", "vel32", "xc", "seen")
        return sum(int(getattr(self, name).nbytes) for name in owned if hasattr(self, name))

    def fill(self, k: CoreParams, pos_m: FloatArray, pz: float, obstacles: Obstacles,
             vel_mps: list[float], goal_dist_m: float = math.inf) -> bool:
        """Write this tick's W from the vehicle position (pz: its height) and the obstacles.

        False if column 0 (offsets, sizes, the cone rows' velocity terms) is not finite; an overflow in
        the speed-scaled columns shows as a NaN in the scores, which the planner checks.

        Offset rows: [o - p along the axis, -r on that axis], so that row . [1; d] = (o - x_i).
        """
        n = self.n
        col = self.col
        if self.n1 > n:                                     # the ground (module docstring)
            gd, rr = k.g_discount, k.robot_radius_m
            big_k = max(0.0, -(gd * (pz - k.r_m - rr) + rr))   # -(v of the lowest candidate), if that is < 0
            col[self.i_ground_h] = big_k
            col[self.i_ground_z] = -(gd * (pz - rr) + rr + big_k)
        if n:
            col_r, col_h = self.col_r, self.col_h
            col_r[:] = obstacles.radius_m
            col_h[:] = obstacles.half_height_m
            _subtract(obstacles.pos_m.T, pos_m[:, None], self.rel)
            if self.planes:
                self._fill_cones(k, obstacles, vel_mps, goal_dist_m)
        total = float(_dot(col, self.ones))                 # NaN, infinity or float32 overflow anywhere
        if n and not self.planes:                           # (the cone rows carry the velocities)
            total += float(_add_reduce(obstacles.vel_mps, None))
        return math.isfinite(total)

    def _fill_cones(self, k: CoreParams, obstacles: Obstacles, vel_mps: list[float], goal_dist_m: float) -> None:
        """The 2 P N cone rows of W.

        For obstacle o and plane j with in-plane offset a and perpendicular a': the relative velocity
        w_i = s d_i - v_o lies in the cone iff R (w.a) > L |w.a'|, R = r_robot + r_o (half-height in
        the vertical plane), L = sqrt(|a|^2 - R^2) clipped at 0; both sides are linear in d_i:
        R [-(v.a), s a] and L [-(v.a'), s a'] (thesis, "Addition of Collision Cone" and its 3-D
        extension; the test is the angle test tan(angle) < R / L without arctangents, and holds as
        L -> 0 inside the grown obstacle). An obstacle farther than R_h + d_rep from the vehicle has
        R = L = 0, so it never matches. Improved cones (sensed axis and half-angle) take
        a = (cos, sin), R = sin(half), L = cos(half) in the x-y plane. The vertical plane is y-z when
        the vehicle moves faster along y than x, else x-z.
        """
        planes = self.planes
        vx, vy, vz = vel_mps
        if planes == 2:
            lat = 1 if abs(vy) > abs(vx) else 0
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        else:
            lat, speed = 0, math.hypot(vx, vy)
        speed0 = self.speed
        speed0[()] = speed
        _multiply(self.rel, speed0, self.y_srel)
        self.vel32[:] = obstacles.vel_mps.T
        _multiply(self.rel_b, self.vel_b, self.y_outer)
        _square(self.rel, self.y_rel2)
        y_c = self.y_c
        y_c[:] = self.cyl_p
        _square(y_c, self.y_c2)
        # (2P, 4, N) unscaled cone rows, then R_j, L_j^2 and the range margin (plane_maps)
        _matmul(plane_maps(k.dims, lat, k.robot_radius_m, k.d_rep_m), self.y, self.xc)
        big_l = self.big_l
        _maximum(big_l, _ZERO, out=big_l)
        _sqrt(big_l, big_l)
        _less_equal(self.margin, _ZERO, self.seen)
        if k.cone_cut > 0.0:            # an obstacle beyond the goal is never on the way: no cone for it
            reach = self.cyl_p[0] + DT(k.robot_radius_m + min(k.d_rep_m, k.cone_cut * goal_dist_m))
            self.seen &= _add_reduce(self.y_rel2, 0) <= reach * reach
        scale = self.scale
        if obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None:
            improved_cones(obstacles, self.x4, scale, planes, speed)
        _multiply(scale, self.seen, scale)
        _multiply(self.x4, self.scale_b, self.rows)

    def run(self, f32: F32Array) -> None:
        """M = W @ F, then the repulsion and the cone counts summed over obstacles into sums (1 or 2, C).

        Row 0: 1/2 sum over obstacles (and the ground) of (1/d - 1/d_rep)^2 for d <= d_rep, d the
        clearance from the candidate to the obstacle's cylinder less the vehicle radius, clipped at
        MIN_CLEARANCE_M; row 1 (with cones): C times the number of cones the candidate lies in.
        """
        _matmul(self.w, f32, self.m)
        xy, h, z, hz = self.xy, self.h, self.z, self.hz
        _square(xy, xy)
        _add(self.x, h, h)
        _sqrt(h, h)                                         # horizontal distance to the axis
        _abs(self.z_rhs, self.z_rhs)                        # vertical distance to the centre (and |L w.a'|)
        _subtract(hz, self.cyl, hz)                         # less the radius, the half-height
        _maximum(hz, self.zero, out=hz)
        _square(hz, hz)
        _add(h, z, z)
        _sqrt(z, z)                                         # distance to the cylinder
        _maximum(z, self.floor, out=z)
        _subtract(z, self.rr, z)                            # clearance d >= MIN_CLEARANCE_M
        _minimum(z, self.d_rep, out=z)                      # d_rep: no repulsion beyond it
        _reciprocal(z, z)
        _subtract(z, self.inv_d_rep, z)
        _square(z, z)                                       # (1/d - 1/d_rep)^2
        if self.planes:
            lhs = self.lhs
            _greater(lhs, self.rhs, lhs)                    # 1 inside the cone (R w.a > L |w.a'|), else 0
        _matmul(self.u, self.tail, self.sums)


def improved_cones(obstacles: Obstacles, x4: F32Array, scale: F32Array, planes: int, speed: float) -> None:
    """Put sensed cones (axis, half-angle; NaN: none) in place of the circle's in the x-y plane.

    x4 (2P, 4, N) holds the unscaled cone rows [-(v . a), s a] (perpendiculars first), scale (2P, N)
    the L and R rows.
    """
    assert obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None
    given = np.isfinite(obstacles.cone_axis_rad) & np.isfinite(obstacles.cone_half_rad)
    if not given.any():
        return
    ax = obstacles.cone_axis_rad[given]
    half = np.minimum(obstacles.cone_half_rad[given], math.pi / 2)
    c, s = np.cos(ax), np.sin(ax)
    vel = obstacles.vel_mps[given]
    zero = np.zeros_like(c)
    x4[planes][:, given] = np.stack([-(vel[:, 0] * c + vel[:, 1] * s), speed * c, speed * s, zero])
    x4[0][:, given] = np.stack([-(vel[:, 0] * s - vel[:, 1] * c), speed * s, -speed * c, zero])
    scale[planes, given] = np.sin(half)
    scale[0, given] = np.cos(half)
