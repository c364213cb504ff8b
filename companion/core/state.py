"""Small frozen value types shared by the planners, the harness and (later) the service.

All vectors are in the project's world frame, ENU (x east, y north, z up, ground at z = 0),
in SI units; conversions from MAVLink's NED/FRD live in `companion.core.frames` only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _vec3(value: object, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {arr.shape}")
    return arr


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Vehicle state as the planner sees it: position, velocity, heading (and tilt, for the GNN)."""

    pos_m: FloatArray
    vel_mps: FloatArray
    yaw_rad: float = 0.0
    t_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0

    @classmethod
    def at(cls, pos_m: object, vel_mps: object = (0.0, 0.0, 0.0), yaw_rad: float = 0.0,
           t_s: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> VehicleState:
        return cls(_vec3(pos_m, "pos_m"), _vec3(vel_mps, "vel_mps"), float(yaw_rad), float(t_s),
                   float(roll_rad), float(pitch_rad))


@dataclass(frozen=True, slots=True)
class Obstacles:
    """N obstacles, each a vertical cylinder bounding the real shape.

    Shapes: pos_m (N, 3) centre, vel_mps (N, 3), radius_m (N,) horizontal radius,
    half_height_m (N,) vertical half-extent. A sphere of radius r is (r, r); a point is (0, 0).
    """

    pos_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    vel_mps: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    radius_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    half_height_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    # optional horizontal collision cone built straight from sensed points (Alsaab and Bicker's
    # improved cone): axis angle (ENU, CCW from east) and half-angle per obstacle; NaN: use the circle
    cone_axis_rad: FloatArray | None = None
    cone_half_rad: FloatArray | None = None
    # optional raw sensed points (K, 3) world ENU the obstacles came from: the GNN's DVZ is cast on them
    points_m: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.pos_m.shape[0]
        if self.pos_m.shape != (n, 3) or self.vel_mps.shape != (n, 3):
            raise ValueError(f"obstacle pos_m and vel_mps must be (N, 3), got {self.pos_m.shape} "
                             f"and {self.vel_mps.shape}")
        if self.radius_m.shape != (n,) or self.half_height_m.shape != (n,):
            raise ValueError(f"obstacle radius_m and half_height_m must be (N,) with N={n}")
        if self.points_m is not None and (self.points_m.ndim != 2 or self.points_m.shape[1] != 3):
            raise ValueError(f"obstacle points_m must be (K, 3), got {self.points_m.shape}")
        for name in ("cone_axis_rad", "cone_half_rad"):
            arr = getattr(self, name)
            if arr is not None and arr.shape != (n,):
                raise ValueError(f"obstacle {name} must be (N,) with N={n}, got {arr.shape}")

    def __len__(self) -> int:
        return int(self.pos_m.shape[0])

    @classmethod
    def build(cls, pos_m: object, radius_m: object, vel_mps: object | None = None,
              half_height_m: object | None = None) -> Obstacles:
        """Convenience constructor from array-likes; velocities default to zero, heights to radii."""
        pos = np.asarray(pos_m, dtype=np.float64).reshape(-1, 3)
        rad = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), (pos.shape[0],)).copy()
        vel = (np.zeros_like(pos) if vel_mps is None
               else np.asarray(vel_mps, dtype=np.float64).reshape(-1, 3))
        hh = rad.copy() if half_height_m is None else np.broadcast_to(
            np.asarray(half_height_m, dtype=np.float64), (pos.shape[0],)).copy()
        return cls(pos, vel, rad, hh)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A planner's output for one tick.

    pos_m is the chosen candidate point (position-mode setpoint); vel_mps is the velocity along the
    chosen direction at the planner's cruise speed, usable as a feed-forward with pos_m or alone as a
    velocity-mode setpoint. dir is the chosen unit direction (the planner's memory for the extra arc
    points); index the chosen candidate; arrived is set when the goal is within one step.
    """

    pos_m: FloatArray
    vel_mps: FloatArray
    dir: FloatArray
    index: int = -1
    arrived: bool = False
    scores: FloatArray | None = None
    # attitude-rate planners (GNN): body FLU roll/pitch/yaw rates and a climb rate for the
    # vertical-speed loop; pos_m then holds the position the vehicle was at (the fallback hold point)
    rates_rad_s: FloatArray | None = None
    climb_mps: float = 0.0
    # a planner that limits its own speed (px4-cp) says how fast it allows; cruise flies no faster
    speed_cap_mps: float = math.inf


def concat_obstacles(parts: Sequence[Obstacles]) -> Obstacles:
    """Several obstacle sets as one (positions, velocities, radii, half-heights); one non-empty set is returned
    as it is, with its own cones and points, which a join of several drops."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return Obstacles()
    if len(parts) == 1:
        return parts[0]
    c = np.concatenate
    return Obstacles(c([p.pos_m for p in parts]), c([p.vel_mps for p in parts]), c([p.radius_m for p in parts]),
                     c([p.half_height_m for p in parts]))
