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
v.d >= |v| L (and v.d > 0), which needs no arctangent and holds as L -> 0 when D <= R.
Obstacles may carry improved cones (Alsaab and Bicker: the outermost tangents of the sensed points,
each grown by the vehicle radius) as an axis and half-angle; those replace the circle's horizontal
cone. In 3-D a horizontal cone (x-y) uses the obstacle's radius and a vertical cone (y-z if the vehicle
moves faster along y, else x-z) its half-height, each adding C; the ground repels through U_rep at
distance G_discount * (z - r_robot) and has no cone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.planning.candidates import circle_directions, extra_directions, sphere_directions
from companion.planning.params import APFParams, PlannerSpec
from companion.state import FloatArray, Obstacles, Setpoint, VehicleState

MIN_CLEARANCE_M = 1e-3  # clearances are clipped here so 1/d stays finite inside an obstacle
# coordinate axes of the cone planes: (P, 2) rows; 3-D picks y-z or x-z by the faster lateral axis
_AXES_2D = np.array([[0, 1]])
_ONES3 = np.ones(3)
_add_reduce = np.add.reduce
_AXES_3D_X = np.array([[0, 1], [0, 2]])
_AXES_3D_Y = np.array([[0, 1], [1, 2]])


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
        """U / eta at each candidate point, shape (C,). Vectorised over candidates x obstacles.

        Written for few numpy calls per tick (the harness runs it at 240 Hz): coordinates are kept
        as contiguous rows (3, C) and (3, N), (C, N) arrays are built by outer operations and then
        updated in place.
        """
        p = self.params
        pos = state.pos_m
        step_t = p.r_m * dirs.T                                 # (3, C) candidate offsets
        to_goal = (goal_m - pos)[:, None] - step_t              # (3, C)
        if self.spec.dims == 2:
            to_goal[2] = 0.0
        to_goal *= to_goal
        d2_goal = _ONES3 @ to_goal
        d_goal = np.sqrt(d2_goal)                               # (C,)
        rep: FloatArray | None = None
        if self.spec.ground:
            clear_g = (pos[2] - p.robot_radius_m) + step_t[2]
            clear_g *= p.G_discount
            np.maximum(clear_g, MIN_CLEARANCE_M, out=clear_g)
            np.divide(1.0, clear_g, out=clear_g)
            clear_g -= 1.0 / p.d_rep_m
            np.maximum(clear_g, 0.0, out=clear_g)
            rep = clear_g * clear_g
        if len(obstacles):
            rel_t = (obstacles.pos_m - pos).T.copy()            # (3, N) vehicle -> obstacle centre
            rep_o = self._repulsion(step_t, rel_t, obstacles) @ np.ones(len(obstacles))
            rep = rep_o if rep is None else rep + rep_o
        score = (0.5 * p.A) * d2_goal
        if rep is not None:
            rep *= d_goal
            rep *= 0.5
            score += rep
        if self.spec.cone and p.C > 0.0 and len(obstacles):
            score += p.C * self._cone_count(state, obstacles, rel_t, dirs)
        return score

    def _repulsion(self, step_t: FloatArray, rel_t: FloatArray, obstacles: Obstacles) -> FloatArray:
        """(1/d - 1/d_rep)^2 where d <= d_rep, else 0, per candidate and obstacle: (C, N).

        d is the clearance from the candidate to the obstacle's bounding cylinder less the vehicle
        radius, clipped at MIN_CLEARANCE_M; max(1/d - 1/d_rep, 0) is zero exactly when d > d_rep.
        """
        p = self.params
        sub = np.subtract.outer
        gap: FloatArray = sub(step_t[0], rel_t[0])
        dy = sub(step_t[1], rel_t[1])
        gap *= gap
        dy *= dy
        gap += dy
        np.sqrt(gap, out=gap)
        if self.spec.dims == 2:                                 # candidates share the vehicle's altitude
            vert = np.abs(rel_t[2]) - obstacles.half_height_m
            if vert.max() > 0.0:
                gap -= obstacles.radius_m
                np.maximum(gap, 0.0, out=gap)
                np.maximum(vert, 0.0, out=vert)
                gap *= gap
                gap += vert * vert
                np.sqrt(gap, out=gap)
                gap -= p.robot_radius_m
            else:                                               # max(max(x - R, 0) - rr, MIN) = max(x - R - rr, MIN)
                gap -= obstacles.radius_m + p.robot_radius_m
        else:
            gap -= obstacles.radius_m
            np.maximum(gap, 0.0, out=gap)
            dz = sub(step_t[2], rel_t[2])
            np.abs(dz, out=dz)
            dz -= obstacles.half_height_m
            np.maximum(dz, 0.0, out=dz)
            dz *= dz
            gap *= gap
            gap += dz
            np.sqrt(gap, out=gap)
            gap -= p.robot_radius_m
        np.maximum(gap, MIN_CLEARANCE_M, out=gap)
        np.divide(1.0, gap, out=gap)
        gap -= 1.0 / p.d_rep_m
        np.maximum(gap, 0.0, out=gap)
        gap *= gap
        return gap

    def _cone_count(self, state: VehicleState, obstacles: Obstacles, rel_t: FloatArray,
                    dirs: FloatArray) -> FloatArray:
        """How many collision cones each candidate's relative velocity lies in, shape (C,).

        v_ro = s d_i - v_o lies in obstacle o's cone iff v_ro . u_o >= |v_ro| cos(alpha_o), u_o the unit
        line of sight and cos(alpha_o) = L / D. Expanded, v_ro . u_o = s (d_i . u_o) - v_o . u_o and
        |v_ro|^2 = s^2 |d_i|^2 - 2 s (d_i . v_o) + |v_o|^2: two matrix products per plane and no
        (C, N, 2) temporaries. The test dot |dot| > |v_ro|^2 cos^2 is false for dot <= 0. Planes are
        stacked (P = 1 planar: x-y; P = 2 in 3-D: x-y and the vertical plane); an obstacle out of
        sensor range gets cos^2 = inf so it never matches.
        """
        p = self.params
        vx, vy, vz = state.vel_mps.tolist()
        vel_t = obstacles.vel_mps.T
        if self.spec.dims == 3:
            axes = _AXES_3D_Y if abs(vy) > abs(vx) else _AXES_3D_X
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            radius = np.empty((2, len(obstacles)))
            radius[0] = obstacles.radius_m
            radius[1] = obstacles.half_height_m
        else:
            axes = _AXES_2D
            speed = math.hypot(vx, vy)
            radius = obstacles.radius_m[None, :]
        radius = radius + p.robot_radius_m                      # (P, N)
        r_pl = rel_t[axes]                                      # (P, 2, N)
        v_pl = vel_t[axes]                                      # (P, 2, N)
        d_pl = dirs.T[axes].transpose(0, 2, 1)                  # (P, C, 2)
        dist2 = r_pl[:, 0] * r_pl[:, 0] + r_pl[:, 1] * r_pl[:, 1]   # (P, N)
        dist2 = np.maximum(dist2, 1e-18)
        cos2 = np.maximum(1.0 - radius * radius / dist2, 0.0)   # cos^2(alpha) = L^2 / D^2
        far = np.sqrt(dist2[0] + rel_t[2] * rel_t[2]) - radius[0] > p.d_rep_m
        cos2[:, far] = np.inf
        u_pl = r_pl / np.sqrt(dist2)[:, None, :]                # (P, 2, N) unit line of sight
        if obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None:
            # improved cones from sensed points replace the circle's cone in the horizontal plane
            given = np.isfinite(obstacles.cone_axis_rad) & np.isfinite(obstacles.cone_half_rad) & ~far
            if given.any():
                ax, half = obstacles.cone_axis_rad[given], np.minimum(obstacles.cone_half_rad[given], math.pi / 2)
                u_pl[0, 0, given], u_pl[0, 1, given] = np.cos(ax), np.sin(ax)
                cos2[0, given] = np.cos(half) ** 2
        vu = (v_pl * u_pl).sum(axis=1)                          # (P, N)   v_o . u_o
        vv = (v_pl * v_pl).sum(axis=1)                          # (P, N)   |v_o|^2
        dd = (d_pl * d_pl).sum(axis=2)                          # (P, C)   |d_i|^2 in the plane
        dot = np.matmul(d_pl, u_pl)                             # (P, C, N)
        dot *= speed
        dot -= vu[:, None, :]
        v2 = np.matmul(d_pl, v_pl)                              # (P, C, N)
        v2 *= -2.0 * speed
        v2 += (speed * speed) * dd[:, :, None]
        v2 += vv[:, None, :]
        v2 *= cos2[:, None, :]                                  # |v_ro|^2 cos^2(alpha)
        dot *= np.abs(dot)
        np.greater(dot, v2, out=dot)                            # 1.0 inside, 0.0 outside
        inside = dot[0] if len(dot) == 1 else dot[0] + dot[1]
        out: FloatArray = np.asarray(inside @ np.ones(inside.shape[1]), dtype=np.float64)
        return out

    def plan(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
             prev: Setpoint | None = None) -> Setpoint:
        """Choose the lowest-potential candidate. Raises PlannerInputError on non-finite input."""
        goal = np.asarray(goal_m, dtype=np.float64)
        _check_finite(("vehicle position", state.pos_m), ("vehicle velocity", state.vel_mps),
                      ("goal", goal))
        if len(obstacles):
            _check_finite(("obstacle positions", obstacles.pos_m), ("obstacle velocities", obstacles.vel_mps),
                          ("obstacle radii", obstacles.radius_m),
                          ("obstacle half-heights", obstacles.half_height_m))
        p = self.params
        planar = self.spec.dims == 2
        px, py, pz = state.pos_m.tolist()
        gx, gy, gz = goal.tolist()
        ox, oy, oz = gx - px, gy - py, (0.0 if planar else gz - pz)
        dist = math.sqrt(ox * ox + oy * oy + oz * oz)
        if dist <= p.r_m:
            # goal within one step: aim at it directly and stop there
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
