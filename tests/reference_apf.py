"""A literal, loop-by-loop transcription of the thesis's multipoint APF-CC scoring, for tests only.

It follows the formulas as printed (arctangent angles for the cone, explicit sums over obstacles),
so the vectorised planner can be checked against an implementation that shares none of its tricks.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.state import Obstacles, VehicleState
from companion.planning.apf import MIN_CLEARANCE_M
from companion.planning.params import PlannerSpec


def _clearance(point: np.ndarray, centre: np.ndarray, radius: float, half_h: float, robot_r: float) -> float:
    radial = max(math.hypot(point[0] - centre[0], point[1] - centre[1]) - radius, 0.0)
    vert = max(abs(point[2] - centre[2]) - half_h, 0.0)
    return max(math.hypot(radial, vert) - robot_r, MIN_CLEARANCE_M)


def _in_cone(v: tuple[float, float], rel: tuple[float, float], r: float) -> bool:
    if math.hypot(*v) < 1e-9:
        return False
    d = math.hypot(*rel)
    if d <= r:                         # inside the grown obstacle: every approaching direction collides
        return v[0] * rel[0] + v[1] * rel[1] > 0
    half = math.atan2(r, math.sqrt(d * d - r * r))
    phi = math.atan2(rel[1], rel[0])
    ang = math.atan2(v[1], v[0])
    diff = math.remainder(ang - phi, math.tau)
    return abs(diff) <= half


def reference_scores(spec: PlannerSpec, state: VehicleState, obstacles: Obstacles, goal: np.ndarray,
                     dirs: np.ndarray) -> np.ndarray:
    p = spec.params
    out = np.zeros(len(dirs))
    planar = spec.dims == 2
    vel = state.vel_mps.copy()
    if planar:
        vel[2] = 0.0
    speed = float(np.linalg.norm(vel))
    g0 = goal - state.pos_m
    if planar:
        g0[2] = 0.0
    reach = min(p.d_rep_m, p.cone_cut * float(np.linalg.norm(g0))) if p.cone_cut > 0 else p.d_rep_m
    for i, d in enumerate(dirs):
        x = state.pos_m + p.r_m * d
        g = goal - x
        if planar:
            g[2] = 0.0
        dg = float(np.linalg.norm(g))
        u = 0.5 * p.k * dg * dg
        if spec.ground:
            cg = max((x[2] - p.robot_radius_m) * p.G_discount, MIN_CLEARANCE_M)
            if cg <= p.d_rep_m:
                u += 0.5 * p.eta * (1 / cg - 1 / p.d_rep_m) ** 2 * dg
        for o in range(len(obstacles)):
            c = obstacles.pos_m[o]
            do = _clearance(x, c, obstacles.radius_m[o], obstacles.half_height_m[o], p.robot_radius_m)
            if do <= p.d_rep_m:
                u += 0.5 * p.eta * (1 / do - 1 / p.d_rep_m) ** 2 * dg
            if spec.cone and p.C > 0:
                rel = c - state.pos_m
                # within range; with a cone cut, nearer than cone_cut x the goal's distance
                seen = np.linalg.norm(rel) - obstacles.radius_m[o] - p.robot_radius_m <= reach
                if not seen:
                    continue
                v_ro = speed * d - obstacles.vel_mps[o]
                if _in_cone((v_ro[0], v_ro[1]), (rel[0], rel[1]), p.robot_radius_m + obstacles.radius_m[o]):
                    u += p.mu
                if not planar:
                    lat = 1 if abs(vel[1]) > abs(vel[0]) else 0
                    if _in_cone((v_ro[lat], v_ro[2]), (rel[lat], rel[2]),
                                p.robot_radius_m + obstacles.half_height_m[o]):
                        u += p.mu
        out[i] = u / p.eta
    return out
