"""Multipoint artificial potential field with collision cones: one core for apf, apf-arc, apf-cc, apf-cc-3d.

Thesis sections "MultiPoint APF method", "Addition of Collision Cone" and "Extension of the
Multipoint APF-CC method to three-dimension". At each candidate point x_i = p + r d_i:

    U_i / eta = 1/2 A d_goal,i^2 + sum_o 1/2 (1/d_o,i - 1/d_rep)^2 d_goal,i [d_o,i <= d_rep]
                + C * (number of collision cones that v_ro,i lies in)

with A = k / eta and mu = eta C, so dividing by eta leaves only A and C (ratio invariance).
d_o,i is the clearance from x_i to obstacle o's bounding cylinder, less the vehicle radius (for a point
vehicle and a point obstacle it is the thesis's distance). The relative velocity for candidate i
against obstacle o is v_ro,i = d_i |v_r| - v_o; it lies in the cone when its angle to the line of
sight is at most atan(R / L), L = sqrt(D^2 - R^2), R = r_robot + r_obstacle. The test is written as
R (v.a) > L |v.a'| (a the line of sight, a' its perpendicular in the plane), which needs no
arctangent and holds as L -> 0 when D <= R.
Obstacles may carry improved cones (Alsaab and Bicker: the outermost tangents of the sensed points,
each grown by the vehicle radius) as an axis and half-angle; those replace the circle's horizontal
cone. In 3-D a horizontal cone (x-y) uses the obstacle's radius and a vertical cone (y-z if the vehicle
moves faster along y, else x-z) its half-height, each adding C; the ground repels through U_rep at
distance G_discount * (z - r_robot) and has no cone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.planning.candidates import circle_directions, extra_directions, sphere_directions
from companion.planning.params import APFParams, PlannerSpec
from companion.state import FloatArray, Obstacles, Setpoint, VehicleState

MIN_CLEARANCE_M = 1e-3  # clearances are clipped here so 1/d stays finite inside an obstacle
# The candidate x obstacle arrays are float32: a numpy call on them costs about half as much as in
# float64, and the product W @ F below several times less. Positions within d_rep keep about 1e-6 m
# (scores agree with the float64 literal formulas to about 1e-4 relative); the cone test can only
# change its answer within about 1e-6 rad of a cone's edge.
_DT = np.float32
F32Array = NDArray[np.float32]
_add_reduce = np.add.reduce


def _plane_maps(dims: int, lat: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Constant maps from an obstacle's offset to its cone-plane vectors; P = 1 planar, 2 in 3-D.

    Plane j is x-y (j = 0) or the vertical plane through axis `lat` (x = 0 or y = 1) and z. For each
    plane the offset's projection a_j and its in-plane perpendicular a_j' (embedded in 3-D) are
    linear in the offset: rel @ g gives (N, 2P*3), blocks [a_0, .., a_P-1, a_0', .., a_P-1'].
    bil (9, 2P) gives -(v . a_j) from the flattened outer product rel x v; sq (3, P+1) gives
    |a_j|^2 and |rel|^2 from rel^2.
    """
    t = np.zeros((3, 4, 3))                  # (offset axis, block, output axis)
    t[0, 0, 0] = t[1, 0, 1] = 1.0            # a_h = (x, y, 0)
    t[lat, 1, lat] = t[2, 1, 2] = 1.0        # a_v = (lat, z)
    t[1, 2, 0], t[0, 2, 1] = 1.0, -1.0       # a_h' = (y, -x, 0)
    t[2, 3, lat], t[lat, 3, 2] = 1.0, -1.0   # a_v' = (z, -lat) on (lat, z)
    if dims == 2:
        t = t[:, [0, 2], :]
    p = t.shape[1] // 2
    sq = np.zeros((3, p + 1))
    sq[0, 0] = sq[1, 0] = 1.0
    if p == 2:
        sq[lat, 1] = sq[2, 1] = 1.0
    sq[:, p] = 1.0
    return t.reshape(3, -1), -t.transpose(0, 2, 1).reshape(9, -1), sq


_PLANE_MAPS = {key: _plane_maps(*key) for key in ((2, 0), (3, 0), (3, 1))}


@lru_cache(maxsize=256)
def _product_template(n: int, ground: int, n_cone_rows: int, r_m: float) -> F32Array:
    """Zeros with -r where the repulsion rows take the candidate offset: (3 (n + ground) + n_cone_rows, 4)."""
    n1 = n + ground
    w = np.zeros((3 * n1 + n_cone_rows, 4), dtype=_DT)
    for k in range(3):
        w[k * n1:k * n1 + n, k + 1] = -r_m
    w.setflags(write=False)
    return w


class PlannerInputError(ValueError):
    """The planner was given input it cannot plan from (non-finite values, wrong shapes)."""


def _check_finite(*named: tuple[str, FloatArray]) -> None:
    """Raise naming the first array with a NaN or infinity; one sum per array on the fast path."""
    total = 0.0
    for _, arr in named:
        total += float(_add_reduce(arr, axis=None))
    if math.isfinite(total):
        return
    for name, arr in named:
        if not np.all(np.isfinite(arr)):
            raise PlannerInputError(f"{name} contains non-finite values: {np.array2string(arr)[:160]}")
    raise PlannerInputError("planner input too large to sum finitely")


def _check_obstacles(obstacles: Obstacles) -> None:
    """Raise naming the obstacle array with a NaN or infinity (before any float32 arithmetic on them)."""
    _check_finite(("obstacle positions", obstacles.pos_m), ("obstacle velocities", obstacles.vel_mps),
                  ("obstacle radii", obstacles.radius_m), ("obstacle half-heights", obstacles.half_height_m))


@dataclass(frozen=True, slots=True)
class MultipointAPF:
    """The multipoint APF(-CC) planner; structure from a PlannerSpec, no I/O, no hidden state.

    The previous choice (for the extra arc points) is passed in as `prev`, so that the same inputs
    always give the same setpoint (replayable, and safe to share between threads).
    """

    spec: PlannerSpec

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def params(self) -> APFParams:
        return self.spec.params

    def directions(self, prev: Setpoint | None) -> FloatArray:
        """Candidate unit directions (C, 3): the fixed set, plus extras around prev.dir if enabled."""
        base = circle_directions(8) if self.spec.dims == 2 else sphere_directions(64)
        if self.spec.arc_points and prev is not None and not prev.arrived:
            x, y, z = prev.dir.tolist()
            n = math.hypot(x, y) if self.spec.dims == 2 else math.sqrt(x * x + y * y + z * z)
            if math.isfinite(n) and n > 1e-9:
                return np.concatenate([base, extra_directions(prev.dir, self.spec.dims)])
        return base

    def scores(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
               dirs: FloatArray) -> FloatArray:
        """U / eta at each candidate point, shape (C,), for unit directions dirs (C, 3).

        Every candidate x obstacle quantity comes from one product M = W @ F: F (4, C) is [1; d_i]
        and each row of W (R, 4) is one obstacle's linear form in d_i, so M (R, C) holds, in blocks
        of rows, the offsets x_i - o along x, y and z (repulsion; a last row per block for the ground
        in 3-D) and the two sides of each cone test (cones). Per-obstacle work is on (N,) arrays,
        per-candidate work on (C,) arrays; a tick makes a fixed number of numpy calls whatever N is.
        """
        p = self.params
        n = len(obstacles)
        ground = 1 if self.spec.ground else 0
        ox, oy, oz = (np.asarray(goal_m, dtype=np.float64) - state.pos_m).tolist()
        if self.spec.dims == 2:
            oz = 0.0
        r = p.r_m
        # |g - r d|^2 = |g|^2 + r^2 - 2 r g.d for unit d
        d2_goal: FloatArray = dirs @ np.array([-2.0 * r * ox, -2.0 * r * oy, -2.0 * r * oz])
        d2_goal += ox * ox + oy * oy + oz * oz + r * r
        np.maximum(d2_goal, 0.0, out=d2_goal)               # a candidate on the goal can round below 0
        score = (0.5 * p.A) * d2_goal
        if n == 0 and not ground:
            return score
        cone = self.spec.cone and p.C > 0.0 and n > 0
        planes = self.spec.dims - 1 if cone else 0          # P = 1 planar, 2 in 3-D; 0 without cones
        if n:
            _check_obstacles(obstacles)
        w, cyl = self._product(state, obstacles, ground, planes)
        f = np.empty((4, len(dirs)), dtype=_DT)
        f[0] = 1.0
        f[1:] = dirs.T
        m = w @ f                                           # (R, C)
        rep = self._repulsion(m, cyl, n + ground, state, dirs)
        rep *= np.sqrt(d2_goal)
        rep *= 0.5
        score += rep
        if cone:
            score += p.C * self._cone_count(m[3 * (n + ground):], planes * n)
        return score

    def _product(self, state: VehicleState, obstacles: Obstacles, ground: int,
                 planes: int) -> tuple[F32Array, F32Array]:
        """W (3 (N + ground) + 2 P N, 4) and the cylinders' (radius, half-height) (2, N + ground).

        Repulsion rows: [o - p along the axis, -r on that axis], so that row . [1; d] = (o - x_i) on
        x, y, z. Cone rows, for obstacle o and plane j with in-plane offset a and perpendicular a':
        the relative velocity w_i = s d_i - v_o lies in the cone iff R (w.a) > L |w.a'|, R = r_robot +
        r_o (half-height in the vertical plane), L = sqrt(|a|^2 - R^2) clipped at 0; both sides
        are linear in d_i: R [-(v.a), s a] and L [-(v.a'), s a'] (thesis, "Addition of Collision
        Cone" and its 3-D extension; the test is the angle test tan(angle) < R / L without
        arctangents, and holds as L -> 0 inside the grown obstacle). An obstacle whose clearance
        from the vehicle exceeds d_rep has R = L = 0, so it never matches. Improved cones (sensed
        axis and half-angle) take a = (cos, sin), R = sin(half), L = cos(half) in the x-y plane.
        """
        p = self.params
        n = len(obstacles)
        n1 = n + ground
        w = _product_template(n, ground, 2 * planes * n, p.r_m).copy()
        cyl = np.zeros((2, n1), dtype=_DT)
        if n == 0:
            return w, cyl
        rel = obstacles.pos_m - state.pos_m                 # (N, 3) vehicle -> obstacle centre
        w[:3 * n1, 0].reshape(3, n1)[:, :n] = rel.T
        cyl[0, :n] = obstacles.radius_m
        cyl[1, :n] = obstacles.half_height_m
        if not planes:
            return w, cyl
        vx, vy, vz = state.vel_mps.tolist()
        if planes == 2:
            lat = 1 if abs(vy) > abs(vx) else 0             # the vertical plane along the faster lateral axis
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        else:
            lat, speed = 0, math.hypot(vx, vy)
        g_map, bil, sq_map = _PLANE_MAPS[(self.spec.dims, lat)]
        a = (rel @ g_map).reshape(n, 2 * planes, 3).transpose(1, 0, 2)   # (2P, N, 3)
        sq = (rel * rel) @ sq_map                           # (N, P + 1): |a_j|^2, |rel|^2
        scale = np.empty((2 * planes, n))                   # rows R_j then L_j
        big_r = scale[:planes]
        np.add(cyl[:planes, :n], p.robot_radius_m, out=big_r)
        big_l = scale[planes:]
        np.subtract(sq[:, :planes].T, big_r * big_r, out=big_l)
        np.maximum(big_l, 0.0, out=big_l)
        np.sqrt(big_l, out=big_l)
        seen = sq[:, planes] <= np.square(big_r[0] + p.d_rep_m)
        va = (rel[:, :, None] * obstacles.vel_mps[:, None, :]).reshape(n, 9) @ bil   # (N, 2P): -(v . a_j)
        if obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None:
            self._improved_cones(obstacles, a, va, scale, planes)
        scale *= seen
        rows = w[3 * n1:].reshape(2 * planes, n, 4)
        np.multiply(a, (speed * scale)[:, :, None], out=rows[:, :, 1:])
        np.multiply(scale, va.T, out=rows[:, :, 0])
        return w, cyl

    @staticmethod
    def _improved_cones(obstacles: Obstacles, a: FloatArray, va: FloatArray, scale: FloatArray,
                        planes: int) -> None:
        """Put sensed cones (axis, half-angle; NaN: none) in place of the circle's in the x-y plane."""
        assert obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None
        given = np.isfinite(obstacles.cone_axis_rad) & np.isfinite(obstacles.cone_half_rad)
        if not given.any():
            return
        ax = obstacles.cone_axis_rad[given]
        half = np.minimum(obstacles.cone_half_rad[given], math.pi / 2)
        c, s = np.cos(ax), np.sin(ax)
        a[0, given] = np.stack([c, s, np.zeros_like(c)], axis=1)
        a[planes, given] = np.stack([s, -c, np.zeros_like(c)], axis=1)
        vel = obstacles.vel_mps[given]
        va[given, 0] = -(vel[:, 0] * c + vel[:, 1] * s)
        va[given, planes] = -(vel[:, 0] * s - vel[:, 1] * c)
        scale[0, given] = np.sin(half)
        scale[planes, given] = np.cos(half)

    def _repulsion(self, m: F32Array, cyl: F32Array, n1: int, state: VehicleState,
                   dirs: FloatArray) -> FloatArray:
        """Sum over obstacles (and the ground) of (1/d - 1/d_rep)^2 for d <= d_rep: (C,).

        d is the clearance from the candidate to the obstacle's bounding cylinder less the vehicle
        radius, clipped at MIN_CLEARANCE_M. m's first 3 n1 rows are the offsets along x, y, z.
        Clearances are carried doubled (2 max(x, 0) = x + |x| is two fast calls where a float32
        maximum is one slow one); the factor cancels in the last relu.
        """
        p = self.params
        rr = p.robot_radius_m
        xy = m[:2 * n1]
        np.square(xy, out=xy)
        h = m[n1:2 * n1]
        np.add(m[:n1], h, out=h)
        np.sqrt(h, out=h)                                   # horizontal distance to the axis
        z = m[2 * n1:3 * n1]
        np.abs(z, out=z)                                    # vertical distance to the centre
        hz = m[n1:3 * n1]
        hz -= cyl.reshape(2 * n1, 1)
        hz += np.abs(hz)                                    # 2 max(., 0): outside the radius, the half-height
        np.square(hz, out=hz)
        np.add(h, z, out=z)
        np.sqrt(z, out=z)                                   # 2 x the distance to the cylinder
        if self.spec.ground:                                # the last row: 2 (G_discount (z - r_robot) + r_robot)
            gd = p.G_discount
            np.multiply(dirs[:, 2], 2.0 * gd * p.r_m, out=z[n1 - 1])
            z[n1 - 1] += 2.0 * (gd * (float(state.pos_m[2]) - rr) + rr)
        np.maximum(z, 2.0 * (rr + MIN_CLEARANCE_M), out=z)
        z -= 2.0 * rr                                       # 2 d, d >= MIN_CLEARANCE_M
        np.reciprocal(z, out=z)
        z -= 0.5 / p.d_rep_m                                # (1/d - 1/d_rep) / 2
        z += np.abs(z)                                      # max(1/d - 1/d_rep, 0)
        np.square(z, out=z)
        out: FloatArray = (np.ones(n1, dtype=_DT) @ z).astype(np.float64)
        return out

    @staticmethod
    def _cone_count(m: F32Array, half: int) -> FloatArray:
        """How many collision cones each candidate's relative velocity lies in: (C,).

        m holds the R (w.a) rows then the L (w.a') rows (see _product), `half` rows each.
        """
        lhs, rhs = m[:half], m[half:]
        np.abs(rhs, out=rhs)
        np.greater(lhs, rhs, out=lhs)                       # 1.0 inside, 0.0 outside
        out: FloatArray = (np.ones(half, dtype=_DT) @ lhs).astype(np.float64)
        return out

    def plan(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
             prev: Setpoint | None = None) -> Setpoint:
        """Choose the lowest-potential candidate. Raises PlannerInputError on non-finite input."""
        goal = np.asarray(goal_m, dtype=np.float64)
        px, py, pz = pos = state.pos_m.tolist()
        gx, gy, gz = goal.tolist()
        if not math.isfinite(sum(pos) + sum(state.vel_mps.tolist()) + gx + gy + gz):
            _check_finite(("vehicle position", state.pos_m), ("vehicle velocity", state.vel_mps), ("goal", goal))
        p = self.params
        planar = self.spec.dims == 2
        ox, oy, oz = gx - px, gy - py, (0.0 if planar else gz - pz)
        dist = math.sqrt(ox * ox + oy * oy + oz * oz)
        if dist <= p.r_m:
            # goal within one step: aim at it directly and stop there (bad obstacles still refused)
            if len(obstacles):
                _check_obstacles(obstacles)
            d = np.array([ox, oy, oz]) / dist if dist > 0.0 else np.zeros(3)
            return Setpoint(pos_m=goal.copy(), vel_mps=np.zeros(3), dir=d, index=-1, arrived=True)
        dirs = self.directions(prev)
        sc = self.scores(state, obstacles, goal, dirs)
        i = int(sc.argmin())
        d = dirs[i].copy()
        dx, dy, dz = d.tolist()
        r = p.r_m
        target = np.array([px + r * dx, py + r * dy, gz if planar else pz + r * dz])
        return Setpoint(pos_m=target, vel_mps=d * p.speed_mps, dir=d, index=i, arrived=False, scores=sc)
