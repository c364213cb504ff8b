"""Cruise: the planner chooses a direction, this decides how fast to fly along it, and anchors the path.

The thesis's planners move the setpoint one candidate radius r (0.2 m) ahead each tick, so the
speed is whatever the autopilot's position loop makes of a 0.2 m error: about 0.4 m/s on our
emulated autopilot and 0.2 m/s on ArduCopter. Here the speed is a setting with a physical bound:

    v = s d,  s = min(cruise, cap_planner, v_goal),  then  v . u_o <= v_stop(c_o)  for every obstacle o

- v_goal = sqrt(2 a dist_ahead) arrives at rest, dist_ahead measured from where the commands already sent
  will have taken the vehicle when this one starts to act (latency t_lat later): a vehicle that flies its
  commands late then slows in time instead of passing the goal and coming back.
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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.core.fields import Checked, bounded
from companion.core.frames import norm_xyz
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.planning.escape import way_blocked
from companion.vehicle.airframe import GRAVITY_MPS2, Airframe

CRUISE = "cruise"
# how a planner's setpoint reaches the autopilot: cruise (this module), or the thesis's own setpoints: the
# candidate point (position), with the planner's velocity as a feed-forward, or that velocity alone
SETPOINT_MODES = (CRUISE, "position", "position+velocity", "velocity")
BRAKE_TILT_FRACTION = 0.5     # plan braking at half the tilt-limited deceleration: the rest is the controller's
# a planner's direction this close to the goal's (half the thesis's extra candidates' angle), with the way there
# clear, is flown as the goal's own (Cruise._straight)
STRAIGHT_RAD = math.pi / 16
STRAIGHT_COS = math.cos(STRAIGHT_RAD)
STRAIGHT_LOOK_M = 5.0
STRAIGHT_CLEAR_M = 0.5


@dataclass(frozen=True, slots=True)
class CruiseConfig(Checked):
    """The governor's physics ([cruise] in the service config). decel_mps2 = 0: the airframe's (half its
    tilt-limited deceleration); latency_s: perception + link + the autopilot's response."""

    WHERE = "cruise"

    decel_mps2: float = bounded(0.0, 0, 50, unit="m/s^2")
    latency_s: float = bounded(0.2, 0, 5, unit="s")
    stop_margin_m: float = bounded(0.1, 0, 10, unit="m")
    max_offset_m: float = bounded(1.0, 0, 10, unit="m")
    # the velocity estimate's bias against its own position's motion, sent as a correction (guidance/bias.py)
    bias_window_s: float = bounded(0.5, 0, 60, unit="s")       # 0: off
    bias_deadband_mps: float = bounded(0.15, 0, 10, unit="m/s")
    bias_max_mps: float = bounded(0.5, 0, 10, unit="m/s")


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

    __slots__ = ("accel", "anchor", "cfg", "decel", "inflight", "inflight_sum", "planar", "radius", "speed", "vel")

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
        self.inflight: deque[tuple[float, float, float, float]] = deque()   # (dt, v dt): commands still to act
        self.inflight_sum = [0.0, 0.0, 0.0, 0.0]                           # their sums: time and displacement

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
        self.inflight.clear()
        self.inflight_sum = [0.0, 0.0, 0.0, 0.0]

    def command(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray, sp: Setpoint,
                dt_s: float, steer: Callable[[FloatArray], FloatArray] | None = None,
                way: Obstacles | None = None) -> CruiseCommand:
        """The command for this tick; dt_s is the time since the previous command. steer, where given, changes
        the wanted velocity before the speed limit (a fleet: this vehicle's share, reciprocal.take_share). way:
        what the straight way to the goal must be clear of before the goal's own direction is flown in place of
        a candidate's near it (default: obstacles; guidance gives what the planner saw, escape's included)."""
        goal = np.asarray(goal_m, dtype=np.float64)
        if sp.arrived:
            self.reset()
            return CruiseCommand(goal.copy(), np.zeros(3), 0.0)
        # the vehicle's own 3-vectors as Python floats: the same IEEE operations in the same order as numpy's on
        # (3,) arrays (frames.norm_xyz for their norms), without a numpy call's cost for each
        d = np.asarray(sp.dir, dtype=np.float64)
        planar = self.planar
        (gx, gy, gz), (px, py, pz) = goal.tolist(), state.pos_m.tolist()
        d = self._straight(d, state.pos_m, gx - px, gy - py, 0.0 if planar else gz - pz,
                           obstacles if way is None else way)
        # the distance to the goal from where the commands still in flight will take the vehicle
        _, ix, iy, iz = self.inflight_sum
        tx, ty, tz = gx - px - ix, gy - py - iy, 0.0 if planar else gz - pz - iz
        if tx * (gx - px) + ty * (gy - py) + tz * (0.0 if planar else gz - pz) < 0.0:
            tx = ty = tz = 0.0           # what is in flight already reaches the goal: ask for nothing more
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
        self._sent(max(dt_s, 0.0), vx, vy, vz)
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

    def _straight(self, d: FloatArray, pos_m: FloatArray, tx: float, ty: float, tz: float,
                  way: Obstacles) -> FloatArray:
        """The goal's own direction where the planner's is within STRAIGHT_RAD of it and the way there (up to
        STRAIGHT_LOOK_M ahead) passes STRAIGHT_CLEAR_M beyond the hull of everything: a candidate heading is
        a step of a discrete set (the thesis's 8 + 2), and flying the nearest one to a goal a few degrees
        aside drifts the path off the line by up to a fifth of the distance."""
        dist = norm_xyz(tx, ty, tz)
        if dist < 1e-6:
            return d
        ux, uy, uz = tx / dist, ty / dist, tz / dist
        dx, dy, dz = d.tolist()
        if (dx * ux + dy * uy) + dz * uz < STRAIGHT_COS:
            return d
        u = np.array([ux, uy, uz])
        ahead = pos_m + u * min(dist, STRAIGHT_LOOK_M)
        if way_blocked(pos_m, ahead, way, self.radius + STRAIGHT_CLEAR_M, self.planar):
            return d
        return u

    def sent_instead(self, vel_mps: FloatArray) -> None:
        """What was sent in place of this tick's command (a guard's cut): that velocity is the one in flight."""
        if self.inflight:
            o, s = self.inflight.pop(), self.inflight_sum
            s[0], s[1], s[2], s[3] = s[0] - o[0], s[1] - o[1], s[2] - o[2], s[3] - o[3]
            dt = o[0]
            vx, vy, vz = vel_mps.tolist()
            self._sent(dt, vx, vy, vz)

    def _sent(self, dt_s: float, vx: float, vy: float, vz: float) -> None:
        """Keep the commands of the last latency_s: the vehicle is still to fly them (a pure-delay model of its
        response, the conservative reading of the measured latency)."""
        q, s = self.inflight, self.inflight_sum
        e = (dt_s, vx * dt_s, vy * dt_s, vz * dt_s)
        q.append(e)
        s[0], s[1], s[2], s[3] = s[0] + e[0], s[1] + e[1], s[2] + e[2], s[3] + e[3]
        while q and s[0] - q[0][0] >= self.cfg.latency_s:
            o = q.popleft()
            s[0], s[1], s[2], s[3] = s[0] - o[0], s[1] - o[1], s[2] - o[2], s[3] - o[3]
        if not q:
            s[0] = s[1] = s[2] = s[3] = 0.0
