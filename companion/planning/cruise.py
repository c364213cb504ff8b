"""Cruise: the planner chooses a direction, this decides how fast to fly along it, and anchors the path.

The thesis's planners move the setpoint one candidate radius r (0.2 m) ahead each tick, so the
speed is whatever the autopilot's position loop makes of a 0.2 m error: about 0.4 m/s on our
emulated autopilot and 0.2 m/s on ArduCopter. Here the speed is a setting with a physical bound:

    v = s d,  s = min(cruise, cap_planner, v_goal),  then  v . u_o <= v_stop(c_o)  for every obstacle o

- v_goal = sqrt(2 a dist_goal) arrives at rest.
- v_stop(c) solves v t_lat + v^2 / (2 a) = c - margin: after the latency t_lat (perception, link,
  the autopilot's response) the vehicle can still brake at a before it comes within `margin` of the
  obstacle's surface; c is the clearance (hull to the obstacle's bounding cylinder), u_o the unit
  vector toward the cylinder's nearest point, d the planner's direction. Only the component of the
  motion toward an obstacle is cut (an obstacle beside the path does not slow the vehicle, and one in
  the way leaves the motion along it, as in PX4's collision prevention), and an obstacle closing in
  lowers its bound by its closing speed. The velocity then changes at most at the tilt-limited
  acceleration.

The command is position + velocity: the velocity as a feed-forward, and a position that keeps
the vehicle on the path it was told to fly. The anchor is a point in the autopilot's local frame moved
along the commands; only the vehicle's offset from it across the current direction is kept (along the
direction the feed-forward sets the pace, so the position term never adds speed), capped at
`max_offset_m`. A vehicle pushed off its line, or an estimate that drifts (its position moving while its
velocity says it is not), is pulled back to it instead of the path starting again from wherever the
vehicle now is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.core.fields import Checked, bounded
from companion.core.frames import norm_xyz
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.vehicle.airframe import GRAVITY_MPS2, Airframe

CRUISE = "cruise"
# how a planner's setpoint reaches the autopilot: cruise (this module), or the thesis's own setpoints: the
# candidate point (position), with the planner's velocity as a feed-forward, or that velocity alone
SETPOINT_MODES = (CRUISE, "position", "position+velocity", "velocity")
BRAKE_TILT_FRACTION = 0.5     # plan braking at half the tilt-limited deceleration: the rest is the controller's


@dataclass(frozen=True, slots=True)
class CruiseConfig(Checked):
    """The governor's physics ([cruise] in the service config). decel_mps2 = 0: the airframe's (half its
    tilt-limited deceleration); latency_s: perception + link + the autopilot's response."""

    WHERE = "cruise"

    decel_mps2: float = bounded(0.0, 0, 50, unit="m/s^2")
    latency_s: float = bounded(0.2, 0, 5, unit="s")
    stop_margin_m: float = bounded(0.1, 0, 10, unit="m")
    max_offset_m: float = bounded(1.0, 0, 10, unit="m")


def stop_speed(clearance_m: FloatArray, decel_mps2: float, latency_s: float, margin_m: float) -> FloatArray:
    """Largest speed (N,) from which the vehicle stops within clearance - margin after latency_s."""
    room = np.maximum(clearance_m - margin_m, 0.0)
    at = decel_mps2 * latency_s
    out: FloatArray = np.sqrt(at * at + 2.0 * decel_mps2 * room) - at
    return out


def nearest_offsets(pos_m: FloatArray, obstacles: Obstacles) -> tuple[FloatArray, FloatArray]:
    """From the vehicle to each obstacle's bounding cylinder: offset to its nearest point (N, 3) and
    the distance (N,), 0 inside. Vectorised over obstacles."""
    return _nearest(obstacles.pos_m - pos_m, obstacles)


def _nearest(rel: FloatArray, obstacles: Obstacles) -> tuple[FloatArray, FloatArray]:
    """nearest_offsets from rel (N, 3), vehicle -> each centre.

    Across: the offset scaled by max(d - r, 0) / d (0 inside the radius); along z: z - clip(z, -h, h), which is
    sign(z) (|z| - h) outside the half-height and +0 within it, exactly; a numpy call costs thousands of
    instructions on a handful of obstacles, so each step here is one call."""
    x, y, z = rel.T
    dxy = np.hypot(x, y)
    scale = np.maximum(dxy - obstacles.radius_m, 0.0) / np.maximum(dxy, 1e-12)
    h = obstacles.half_height_m
    off = np.empty_like(rel)
    off[:, :2] = rel[:, :2] * scale[:, None]
    off[:, 2] = z - np.minimum(np.maximum(z, -h), h)
    off[:, 2] += 0.0            # +0, not -0, within the half-height (z = -0.0 on a flat obstacle gave -0.0)
    return off, np.sqrt(np.add.reduce(off * off, axis=1))           # (np.linalg.norm's sum)


def toward(pos_m: FloatArray, obstacles: Obstacles) -> tuple[FloatArray, FloatArray]:
    """Unit vectors (N, 3) from the vehicle toward each obstacle's nearest point (toward its centre from
    inside), and the distances (N,) to those points (0 inside)."""
    rel = obstacles.pos_m - pos_m
    off, dist = _nearest(rel, obstacles)
    outside = dist > 1e-9
    if np.count_nonzero(outside) == len(outside):     # every one outside: |off| is dist (> 1e-12), computed alike
        return off / dist[:, None], dist
    u = np.where(outside[:, None], off, rel)
    return u / np.maximum(np.sqrt(np.add.reduce(u * u, axis=1)), 1e-12)[:, None], dist   # (np.linalg.norm's sum)


_DOWN = np.array([[0.0, 0.0, -1.0]])
_DOWN.flags.writeable = False


def limit_velocity(state: VehicleState, obstacles: Obstacles, vel_mps: FloatArray, robot_radius_m: float,
                   cfg: CruiseConfig, decel_mps2: float, ground: bool = False, passes: int = 3) -> FloatArray:
    """vel_mps (3,) with its component toward each obstacle (and the ground) cut to what can still stop short
    of it; the rest of the motion is kept, so the vehicle slides along what it may not approach (as PX4's
    collision prevention does) instead of stopping dead in front of it.

    The constraint of obstacle o is v . u_o <= allowed_o (u_o (N, 3) toward its nearest point); each pass
    removes the excess of the worst-violated one (a few passes: one per face met at once; vectorised over
    obstacles within a pass)."""
    a, lat, margin = decel_mps2, cfg.latency_s, cfg.stop_margin_m
    rows: list[FloatArray] = []
    lims: list[FloatArray] = []
    if len(obstacles):
        u, dist = toward(state.pos_m, obstacles)
        away = np.add.reduce(obstacles.vel_mps * u, axis=1)          # the obstacle's own speed away from us
        rows.append(u)
        lims.append(np.maximum(stop_speed(dist - robot_radius_m, a, lat, margin) + np.minimum(away, 0.0), 0.0))
    if ground:
        rows.append(_DOWN)
        lims.append(stop_speed(np.array([float(state.pos_m[2]) - robot_radius_m]), a, lat, margin))
    if not rows:
        return vel_mps
    u_all, lim = (rows[0], lims[0]) if len(rows) == 1 else (np.concatenate(rows), np.concatenate(lims))
    return project_below(vel_mps, u_all, lim, passes)


def project_below(vel_mps: FloatArray, u: FloatArray, lim: FloatArray, passes: int = 3) -> FloatArray:
    """vel_mps (3,) moved as little as the passes find so that u_i . v <= lim_i for every row u_i of u (N, 3):
    each pass removes the excess of the worst-violated constraint (one pass per face met at once), then what
    is left is scaled down until none remains (lim (N,) >= 0); a bound of 0 still broken then gives 0."""
    v = np.array(vel_mps, dtype=np.float64)
    uv = u @ v
    for _ in range(passes):
        excess = uv - lim
        i = int(excess.argmax())
        if excess[i] <= 1e-9:
            if excess[i] <= 0.0:      # u.v <= lim everywhere: no ratio below can exceed 1, nothing to scale
                return v
            break
        v -= excess[i] * u[i]
        uv = u @ v
    # the passes can leave a small excess on a face met at an angle: scale what is left so none remains (a
    # negative bound, an obstacle to give way to, is left to the passes: no scaling meets it)
    pos = lim > 0.0
    worst = float(np.maximum.reduce(np.where(pos, uv / np.where(pos, lim, 1.0), 0.0), initial=0.0))
    out = v / worst if worst > 1.0 else v
    # a bound of 0 (an obstacle too near to approach at all, or one closing in) that the passes left broken
    # cannot be met by scaling: stand still rather than close on it
    zero = lim == 0.0
    if zero.any() and float((u[zero] @ out).max()) > 1e-9:
        return np.zeros_like(out)
    return out


@dataclass(frozen=True, slots=True)
class CruiseCommand:
    """What the autopilot is sent: a position and a velocity feed-forward (ENU)."""

    pos_m: FloatArray
    vel_mps: FloatArray
    speed_mps: float


class Cruise:
    """Turns a planner's setpoint into a cruise command; keeps the path's anchor between ticks."""

    __slots__ = ("accel", "anchor", "cfg", "decel", "planar", "radius", "speed", "vel")

    def __init__(self, cfg: CruiseConfig, speed_mps: float, decel_mps2: float, robot_radius_m: float,
                 planar: bool) -> None:
        self.cfg = cfg.validate()
        if not (math.isfinite(speed_mps) and speed_mps > 0 and math.isfinite(decel_mps2) and decel_mps2 > 0):
            raise ValueError(f"cruise speed {speed_mps!r} m/s and deceleration {decel_mps2!r} m/s^2 must be > 0")
        self.speed = float(speed_mps)
        self.decel = float(decel_mps2)
        self.accel = 2.0 * self.decel        # the command changes no faster than the vehicle can follow
        self.vel: FloatArray | None = None   # the previous command's velocity
        self.radius = float(robot_radius_m)
        self.planar = planar                 # a planar planner flies at the goal's altitude; 3-D ones mind the ground
        self.anchor: FloatArray | None = None    # the path's anchor point (local frame), None: a new path

    @classmethod
    def for_airframe(cls, af: Airframe, robot_radius_m: float, planar: bool, speed_mps: float | None = None,
                     cfg: CruiseConfig | None = None) -> Cruise:
        """speed_mps None or <= 0: the airframe's cruise speed; cfg.decel_mps2 0: half its tilt-limited one."""
        c = cfg or CruiseConfig()
        speed = af.cruise_speed_mps if speed_mps is None or speed_mps <= 0 else speed_mps
        decel = c.decel_mps2 if c.decel_mps2 > 0 else BRAKE_TILT_FRACTION * GRAVITY_MPS2 * math.tan(af.max_tilt_rad)
        return cls(c, min(speed, af.max_speed_mps), decel, robot_radius_m, planar)

    def reset(self) -> None:
        """Start a new path from where the vehicle is (engagement, a new goal, after a hold)."""
        self.anchor = None
        self.vel = None

    def command(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray, sp: Setpoint,
                dt_s: float, steer: Callable[[FloatArray], FloatArray] | None = None) -> CruiseCommand:
        """The command for this tick; dt_s is the time since the previous command. steer, where given, changes
        the wanted velocity before the speed limit (a fleet: this vehicle's share, reciprocal.take_share)."""
        goal = np.asarray(goal_m, dtype=np.float64)
        if sp.arrived:
            self.reset()
            return CruiseCommand(goal.copy(), np.zeros(3), 0.0)
        # the vehicle's own 3-vectors as Python floats: the same IEEE operations in the same order as numpy's on
        # (3,) arrays (frames.norm_xyz for their norms), without a numpy call's cost for each
        d = np.asarray(sp.dir, dtype=np.float64)
        planar = self.planar
        (gx, gy, gz), (px, py, pz) = goal.tolist(), state.pos_m.tolist()
        tx, ty, tz = gx - px, gy - py, 0.0 if planar else gz - pz
        dist_goal = norm_xyz(tx, ty, tz)
        s = max(min(self.speed, sp.speed_cap_mps, math.sqrt(2.0 * self.decel * dist_goal)), 0.0)
        wish = d * s if steer is None else steer(d * s)
        want = limit_velocity(state, obstacles, wish, self.radius, self.cfg, self.decel, not planar)
        # the velocity moves toward what is wanted at most `accel` per second: a planner flipping between
        # candidate directions, or a limit that tightens, never asks for a step the vehicle cannot fly
        # (braking at accel >= decel keeps the stopping distances the limit assumed)
        wx, wy, wz = want.tolist()
        bx, by, bz = (state.vel_mps if self.vel is None else self.vel).tolist()
        sx, sy, sz = wx - bx, wy - by, wz - bz
        n_step = norm_xyz(sx, sy, sz)
        lim = self.accel * max(dt_s, 0.0)
        if n_step <= lim:
            vx, vy, vz = wx, wy, wz
        else:
            k = lim / n_step
            vx, vy, vz = bx + sx * k, by + sy * k, bz + sz * k
        if planar:
            vz = 0.0
        vel = self.vel = np.array([vx, vy, vz])
        speed = norm_xyz(vx, vy, vz)
        ax, ay, az = (vx / speed, vy / speed, vz / speed) if speed > 1e-3 else d.tolist()
        # the anchor is a point in the local frame, moved along each command: the vehicle's offset from it
        # across this command's direction is kept (bounded), so a vehicle pushed off its line, or an estimate
        # that drifts while its velocity says it does not, is pulled back; along the direction the feed-forward
        # alone sets the pace
        if self.anchor is None:
            ox = oy = oz = 0.0
        else:
            qx, qy, qz = self.anchor.tolist()
            ox, oy, oz = qx - px, qy - py, qz - pz
        across = (ox * ax + oy * ay) + oz * az
        ox, oy, oz = ox - across * ax, oy - across * ay, oz - across * az
        if planar:
            oz = 0.0
        n = norm_xyz(ox, oy, oz)
        if n > self.cfg.max_offset_m:
            k = self.cfg.max_offset_m / n
            ox, oy, oz = ox * k, oy * k, oz * k
        dt = max(dt_s, 0.0)
        self.anchor = np.array([px + ox + vx * dt, py + oy + vy * dt, pz + oz + vz * dt])
        target = np.array([px + ox, py + oy, gz if planar else pz + oz])
        return CruiseCommand(target, vel, speed)
