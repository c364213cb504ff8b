"""Escape from the potential field's local minima: virtual obstacles where progress stalls.

The multipoint APF stalls where attraction and repulsion balance: in front of a wall wider than its
candidate circle sees round (the thesis's A = 100 line-of-obstacles case), at the bottom of a U. The
fix keeps the method's character, a potential: when the distance to the goal has not shrunk by
`progress_m` for `stall_s` and a real obstacle lies on the straight way to the goal, a virtual
obstacle (a cylinder of `radius_m`) is placed just ahead of the vehicle, toward the goal. It fills the
minimum, so the field's lowest point moves off it; the vehicle slides along the obstacle, and where it
stalls again another is added, until the field has no minimum left between it and the goal. With the
way to the goal free there is no minimum to fill, only a slow approach (an overshoot and a return past
the goal): a virtual obstacle there would stand between the vehicle and the goal, and a ring of them
round the goal would keep it out. Virtual obstacles live until the goal changes (at most
`max_virtual`, the oldest dropped first). They are the planner's only: speed limits and collision
tests see the real obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.fields import Checked, bounded
from companion.core.frames import norm_xyz
from companion.core.state import FloatArray, Obstacles

GAP_S = 0.5     # updates further apart than this: the time between is not counted as stalling


@dataclass(frozen=True, slots=True)
class EscapeConfig(Checked):
    """[escape] in the service config; stall_s = 0 switches escape off."""

    WHERE = "escape"

    stall_s: float = bounded(2.0, 0, 600, unit="s")
    progress_m: float = bounded(0.25, 0, 10, unit="m", lo_open=True)
    radius_m: float = bounded(0.4, 0, 10, unit="m", lo_open=True)
    max_virtual: int = bounded(32, 1, 1000)


class Escape:
    """Watches progress toward the goal and adds virtual obstacles where it stalls."""

    __slots__ = ("best_m", "best_t", "centres", "cfg", "clear_m", "held", "last_t", "planar")

    def __init__(self, cfg: EscapeConfig, robot_radius_m: float, planar: bool) -> None:
        self.cfg = cfg.validate()
        self.planar = planar
        self.clear_m = float(robot_radius_m) + 0.1     # the vehicle's clearance to a new virtual obstacle
        self.centres = np.zeros((0, 3))
        self.best_m = math.inf
        self.best_t = 0.0
        self.last_t = -math.inf
        self.held = False

    @property
    def enabled(self) -> bool:
        return self.cfg.stall_s > 0

    def reset(self) -> None:
        """A new goal: forget the virtual obstacles and the progress made."""
        self.centres = np.zeros((0, 3))
        self.best_m = math.inf

    def hold(self) -> None:
        """The vehicle is held (a failsafe, no goal, standing by): the time until the next update is no stall."""
        self.held = True

    def update(self, t_s: float, pos_m: FloatArray, goal_m: FloatArray, obstacles: Obstacles) -> bool:
        """Note this tick's position among the real obstacles; True when a virtual obstacle was just added."""
        if not self.enabled:
            return False
        if (self.held or t_s - self.last_t > GAP_S) and math.isfinite(self.last_t):
            self.best_t += t_s - self.last_t         # time not spent flying (a hold, a link outage) is no stall
        self.held = False
        self.last_t = t_s
        (gx, gy, gz), (px, py, pz) = np.asarray(goal_m, dtype=np.float64).tolist(), pos_m.tolist()
        tz = 0.0 if self.planar else gz - pz
        dist = norm_xyz(gx - px, gy - py, tz)       # |to_goal| as np.linalg.norm computes it, in floats: every tick
        if dist < self.best_m - self.cfg.progress_m or not math.isfinite(self.best_m):
            self.best_m, self.best_t = dist, t_s
            return False
        if t_s - self.best_t < self.cfg.stall_s or dist <= 2.0 * (self.cfg.radius_m + self.clear_m):
            return False                             # near the goal a virtual obstacle would cover it
        to_goal = np.array([gx - px, gy - py, tz])
        if not way_blocked(pos_m, pos_m + to_goal, obstacles, self.clear_m, self.planar):
            self.best_m, self.best_t = dist, t_s    # a slow approach on a free way, not a minimum
            return False
        centre = pos_m + to_goal / max(dist, 1e-9) * (self.cfg.radius_m + self.clear_m)
        self.centres = np.vstack([self.centres, centre])[-self.cfg.max_virtual:]
        self.best_m, self.best_t = dist, t_s        # a fresh chance from here
        return True

    def augment(self, obstacles: Obstacles, flight_z_m: float) -> Obstacles:
        """The obstacles the planner sees: the real ones and the virtual ones (still, at flight level
        when planar)."""
        k = len(self.centres)
        if k == 0:
            return obstacles
        r = self.cfg.radius_m
        centres = self.centres.copy()
        if self.planar:
            centres[:, 2] = flight_z_m
        cat = np.concatenate
        cones: tuple[FloatArray | None, FloatArray | None] = (None, None)
        if obstacles.cone_axis_rad is not None and obstacles.cone_half_rad is not None:
            cones = (cat([obstacles.cone_axis_rad, np.full(k, np.nan)]),
                     cat([obstacles.cone_half_rad, np.full(k, np.nan)]))
        return Obstacles(cat([obstacles.pos_m, centres]), cat([obstacles.vel_mps, np.zeros((k, 3))]),
                         cat([obstacles.radius_m, np.full(k, r)]),
                         cat([obstacles.half_height_m, np.full(k, r if not self.planar else 1.5)]),
                         *cones, obstacles.points_m)


def way_blocked(from_m: FloatArray, to_m: FloatArray, obstacles: Obstacles, clear_m: float, planar: bool,
                step_m: float = 0.1, max_samples: int = 256) -> bool:
    """Whether the straight way from_m -> to_m passes within clear_m of an obstacle's cylinder.

    The way is sampled every step_m (at most max_samples points); samples (S,) x obstacles (M,) at once:
    horizontal distance to each axis less the radius, and (3-D) height off each centre less the
    half-height. Planar, every obstacle spans the flight level, as a planar planner sees it.
    """
    r = obstacles.radius_m
    if len(r) == 0:
        return False
    seg = np.asarray(to_m, dtype=np.float64) - from_m
    n = int(min(max_samples, max(2, math.ceil(float(np.linalg.norm(seg)) / step_m) + 1)))
    s = from_m + np.linspace(0.0, 1.0, n)[:, None] * seg                               # (S, 3)
    p = obstacles.pos_m
    side = np.hypot(s[:, None, 0] - p[None, :, 0], s[:, None, 1] - p[None, :, 1]) - r[None, :]
    if planar:
        return bool(np.any(side < clear_m))
    up = np.abs(s[:, None, 2] - p[None, :, 2]) - obstacles.half_height_m[None, :]
    return bool(np.any((side < clear_m) & (up < clear_m)))
