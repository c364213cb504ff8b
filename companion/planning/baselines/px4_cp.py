"""`px4-cp`: PX4's Collision Prevention in front of a fly-to-the-goal setpoint, from its published description.

PX4 keeps a map of 36 bins of 10 degrees around the vehicle (body frame), each holding the distance
to the nearest obstacle seen in it. Here the map is built from the obstacles' bounding cylinders that
reach within CP_DIST of the vehicle's altitude: an obstacle fills every bin its angular width reaches,
at the distance to its edge; a bin with nothing in it reads the scanner's range (`scan_range`). Then,
as PX4 does each tick:

1. Guidance (CP_GUIDE_ANG): the wanted direction (straight to the goal) may move to another bin within
   CP_GUIDE_ANG either side; each bin costs 0.5 CP_DIST per bin of deviation, less its distance and the
   mean distance of it and its two neighbours; the cheapest wins (the first on a tie).
2. Limit: for every bin in front of the (new) direction, the vehicle must stop CP_DIST short of it,
   allowing for CP_DELAY of latency at the current speed towards it: the speed allowed towards the bin is
   min(MPC_XY_P * room, the speed that can brake within room under MPC_ACC_HOR and MPC_JERK_MAX), room
   = distance - CP_DIST - delay distance (>= 0), and the speed along the direction is at most that divided
   by the projection of the direction on the bin. So no velocity component points at a bin closer than CP_DIST.

CP is no planner: it flies straight at the goal and only slows and slides; it stops in front of a wall.
PX4 ships CP_DIST = -1 (off); a disabled peer compares nothing, so the default here is 0.5 m (the hull's
0.2 m plus 0.3 m). A CP_DIST <= 0 switches prevention off, as in PX4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.fields import Checked, bounded
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.planning.baselines import params as baseline_params
from companion.planning.baselines.geometry import arrived, check_inputs, in_band, wrap_pi
from companion.planning.params import APFParams, ParamError

NAME = "px4-cp"
BIN_DEG = 10.0                   # PX4's internal map resolution
N_BINS = int(360 / BIN_DEG)
MIN_PROJECTION = 0.01            # bins this nearly square to the direction do not limit it (PX4's guard)


@dataclass(frozen=True, slots=True)
class CollisionPreventionParams(Checked):
    """PX4's names and shipped defaults (CP_*, MPC_*), except CP_DIST (see the module doc); speed, r ours.

    cp_dist_m: CP_DIST, the distance to keep. cp_delay_s: CP_DELAY, sensor plus tracking latency.
    guide_ang_deg: CP_GUIDE_ANG. xy_p_per_s: MPC_XY_P, the position loop's gain. acc_hor_mps2:
    MPC_ACC_HOR. jerk_max_mps3: MPC_JERK_MAX. scan_range_m: what an empty bin reads (the bridge's
    scanner range). speed_mps: the wanted speed towards the goal (as APFParams.speed). r_m: the
    position setpoint lies r_m * (speed allowed / speed) ahead (as APFParams.r, shorter when limited).
    """

    PREFIX = f"planner {NAME}: parameter "
    ERROR = ParamError

    cp_dist_m: float = bounded(0.5, -1, 15, name="CP_DIST")
    cp_delay_s: float = bounded(0.4, 0, 1, name="CP_DELAY")
    guide_ang_deg: float = bounded(30.0, 0, 90, name="CP_GUIDE_ANG")
    xy_p_per_s: float = bounded(0.95, 0, 2, name="MPC_XY_P")
    acc_hor_mps2: float = bounded(3.0, 0, 15, lo_open=True, name="MPC_ACC_HOR")
    jerk_max_mps3: float = bounded(8.0, 0, 500, lo_open=True, name="MPC_JERK_MAX")
    scan_range_m: float = bounded(40.0, 0, 655, lo_open=True, name="scan_range")
    speed_mps: float = bounded(APFParams().speed_mps, 0, 50, lo_open=True, name="speed")
    r_m: float = bounded(APFParams().r_m, 0, 100, lo_open=True, name="r")

    def as_dict(self) -> dict[str, float]:
        return baseline_params.as_dict(self)


def braking_speed(jerk_mps3: float, acc_mps2: float, room_m: FloatArray) -> FloatArray:
    """Highest speed that still stops within room_m (any shape) when deceleration ramps up at jerk_mps3 to
    at most acc_mps2: the positive root of v^2 + (4 a^2 / j) v - 2 a d = 0 (PX4's trajectory rule)."""
    b = 4.0 * acc_mps2 * acc_mps2 / jerk_mps3
    out: FloatArray = 0.5 * (np.sqrt(b * b + 8.0 * acc_mps2 * np.maximum(room_m, 0.0)) - b)
    return out


@dataclass(frozen=True, slots=True)
class CollisionPrevention:
    """The planner: plain object, no I/O; the same inputs give the same setpoint."""

    params: CollisionPreventionParams = field(default_factory=CollisionPreventionParams)
    _offsets: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.params.validate()
        object.__setattr__(self, "_offsets", np.radians(np.arange(N_BINS) * BIN_DEG))

    @classmethod
    def build(cls, preset: str | None = None, overrides: dict[str, float] | None = None) -> CollisionPrevention:
        """From PX4's defaults, an optional preset (baselines/presets.toml) and NAME=VALUE overrides on top."""
        values = {**(baseline_params.preset(NAME, preset) if preset else {}), **(overrides or {})}
        return cls(baseline_params.with_overrides(CollisionPreventionParams(), values, NAME))

    @property
    def name(self) -> str:
        return NAME

    def bin_angles(self, yaw_rad: float) -> FloatArray:
        """World (ENU) direction of each bin's centre, (36,): the map turns with the vehicle's heading."""
        return wrap_pi(yaw_rad + self._offsets)

    def distances(self, pos_m: FloatArray, yaw_rad: float, centres: FloatArray, radii: FloatArray) -> FloatArray:
        """The obstacle map (36,): per bin, the distance from pos_m (2,) to the nearest obstacle edge in it.

        centres (N, 2), radii (N,); an obstacle fills the bins within its angular half-width (plus half a bin)
        of its bearing; the vehicle inside an obstacle reads 0 in every bin.
        """
        rel = centres - pos_m                                                   # (N, 2)
        d = np.hypot(rel[:, 0], rel[:, 1])                                      # (N,)
        half = np.arcsin(np.clip(radii / np.maximum(d, 1e-12), 0.0, 1.0))       # (N,)
        gap = np.abs(wrap_pi(self.bin_angles(yaw_rad)[:, None] - np.arctan2(rel[:, 1], rel[:, 0])))   # (36, N)
        seen = gap <= half + math.radians(BIN_DEG / 2)
        edge = np.broadcast_to(np.maximum(d - radii, 0.0), seen.shape)
        out: FloatArray = np.where(seen, edge, self.params.scan_range_m).min(axis=1, initial=self.params.scan_range_m)
        return np.minimum(out, self.params.scan_range_m)

    def guide(self, wanted_bin: int, dist: FloatArray) -> int:
        """CP_GUIDE_ANG: the bin within the guidance angle of wanted_bin with the lowest cost (see module doc)."""
        p = self.params
        g = math.floor(p.guide_ang_deg / BIN_DEG)
        span = np.arange(wanted_bin - g, wanted_bin + g + 1)                    # (2g+1,)
        window = dist[(span[:, None] + np.arange(-1, 2)) % N_BINS].mean(axis=1)
        cost = 0.5 * p.cp_dist_m * np.abs(span - wanted_bin) - window - dist[span % N_BINS]
        return int(span[int(cost.argmin())] % N_BINS)

    def allowed_speed(self, direction_rad: float, vel_mps: FloatArray, angles: FloatArray,
                      dist: FloatArray, speed_mps: float) -> float:
        """Largest speed along direction_rad (<= speed_mps) that keeps every bin in front CP_DIST away.

        vel_mps (2,) the current horizontal velocity; angles, dist (36,) the map.
        """
        p = self.params
        bins = np.column_stack([np.cos(angles), np.sin(angles)])                # (36, 2)
        proj = bins @ np.array([math.cos(direction_rad), math.sin(direction_rad)])
        towards = np.maximum(bins @ vel_mps, 0.0)                               # current speed at each bin
        room = np.maximum(dist - p.cp_dist_m - towards * p.cp_delay_s, 0.0)
        limit = np.minimum(p.xy_p_per_s * room, braking_speed(p.jerk_max_mps3, p.acc_hor_mps2, room))
        front = proj > MIN_PROJECTION
        per_bin = limit[front] / proj[front]
        return float(min(speed_mps, per_bin.min(initial=math.inf)))

    def plan(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
             prev: Setpoint | None = None) -> Setpoint:
        """Straight at the goal, redirected and slowed by the map; PlannerInputError on bad input."""
        goal = check_inputs(state, obstacles, goal_m)
        p = self.params
        pos = state.pos_m
        dx, dy = float(goal[0] - pos[0]), float(goal[1] - pos[1])
        if math.hypot(dx, dy) <= p.r_m:
            return arrived(pos, goal)
        direction = math.atan2(dy, dx)
        speed = p.speed_mps
        limit = math.inf                    # what collision prevention allows along the direction
        index = -1
        if p.cp_dist_m > 0:
            centres, radii = in_band(obstacles, float(pos[2]), p.cp_dist_m)   # nearer than CP_DIST above or below
            angles = self.bin_angles(state.yaw_rad)
            dist = self.distances(pos[:2].copy(), state.yaw_rad, centres, radii)
            wanted = round(float(wrap_pi(direction - state.yaw_rad)) / math.radians(BIN_DEG)) % N_BINS
            index = self.guide(wanted, dist)
            if index != wanted:
                direction = float(angles[index])
            limit = self.allowed_speed(direction, state.vel_mps[:2].copy(), angles, dist, math.inf)
            speed = min(p.speed_mps, limit)
        c, s = math.cos(direction), math.sin(direction)
        ahead = p.r_m * speed / p.speed_mps
        out = np.array([pos[0] + ahead * c, pos[1] + ahead * s, goal[2], speed * c, speed * s, 0.0, c, s, 0.0])
        # in cruise mode the speed is the cruise governor's (the same stopping rule for every planner, a
        # constraint on the velocity toward each obstacle as CP's own); the limit above paces the thesis's
        # position and velocity setpoints
        return Setpoint(out[:3], out[3:6], out[6:], index, False)
