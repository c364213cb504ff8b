"""Reduced quadrotor model and the emulated AR.Drone-style autopilot of the fast harness.

The model is what the AR.Drone 2.0 firmware exposes: roll/pitch angle commands limited to max tilt,
a vertical-speed command limited to max vz, a yaw-rate command limited to max yaw rate. Attitude
follows its command with a first-order lag, collective thrust follows the vertical-speed loop with
the motors' first-order lag and saturates at the airframe's maximum thrust, drag is linear.
On top sits the cascaded position -> velocity -> attitude controller that follows the planner's
setpoint. Scalar math on Python floats: at one vehicle this is several times faster than numpy.

Frames: world ENU, body FLU. Thrust direction R e_z = Rz(yaw) (cos(roll) sin(pitch), -sin(roll),
cos(roll) cos(pitch)): positive pitch accelerates forward, positive roll to the right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.state import FloatArray, VehicleState
from companion.vehicle.airframe import GRAVITY_MPS2, Airframe
from companion.vehicle.loops import collective_n


def _or0(v: float) -> float:
    f = float(v)
    return f if math.isfinite(f) else 0.0


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else -lim if v < -lim else v


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """The firmware interface: tilt angles (rad), vertical speed (m/s, up), yaw rate (rad/s, CCW)."""

    roll_rad: float
    pitch_rad: float
    vz_mps: float
    yaw_rate_rad_s: float


class QuadModel:
    """One vehicle's reduced dynamics; mutable simulator state advanced by `step`."""

    __slots__ = ("af", "pitch", "roll", "thrust_n", "vel", "x", "y", "yaw", "z")

    def __init__(self, airframe: Airframe, pos_m: FloatArray, yaw_rad: float = 0.0) -> None:
        self.af = airframe
        self.x, self.y, self.z = (float(v) for v in pos_m)
        self.vel = [0.0, 0.0, 0.0]
        self.roll = 0.0
        self.pitch = 0.0
        self.yaw = float(yaw_rad)
        self.thrust_n = airframe.mass_kg * GRAVITY_MPS2  # start hovering

    @property
    def pos(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    def vehicle_state(self, t_s: float) -> VehicleState:
        vx, vy, vz = self.vel
        pv = np.array([self.x, self.y, self.z, vx, vy, vz])
        return VehicleState(pv[:3], pv[3:], self.yaw, t_s, self.roll, self.pitch)

    def step(self, cmd: AttitudeCommand, dt_s: float) -> None:
        """Advance one physics step under a firmware-level command (limits applied here)."""
        af = self.af
        tilt, vz_max, yr_max = af.max_tilt_rad, af.max_vz_mps, af.max_yaw_rate_rad_s
        # limits inline (this runs every physics step): clip to [-limit, limit]; vz in the vertical-speed loop
        roll_c, pitch_c, yaw_rate = cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rad_s
        roll_c = tilt if roll_c > tilt else -tilt if roll_c < -tilt else roll_c
        pitch_c = tilt if pitch_c > tilt else -tilt if pitch_c < -tilt else pitch_c
        yaw_rate = yr_max if yaw_rate > yr_max else -yr_max if yaw_rate < -yr_max else yaw_rate
        a_att = dt_s / (af.attitude_time_constant_s + dt_s)
        self.roll += (roll_c - self.roll) * a_att
        self.pitch += (pitch_c - self.pitch) * a_att
        self.yaw = math.remainder(self.yaw + yaw_rate * dt_s, math.tau)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        m = af.mass_kg
        vx, vy, vz = self.vel
        # the firmware's vertical-speed loop (companion.vehicle.loops) -> collective thrust, through the motors' lag
        t_cmd = collective_n(cmd.vz_mps, vz, cr * cp, af, vz_max)
        self.thrust_n += (t_cmd - self.thrust_n) * (dt_s / (af.motor_time_constant_s + dt_s))
        a = self.thrust_n / m
        bx, by = cr * sp, -sr
        drag = af.linear_drag_per_s
        ax = a * (cy * bx - sy * by) - drag * vx
        ay = a * (sy * bx + cy * by) - drag * vy
        az = a * cr * cp - GRAVITY_MPS2 - drag * vz
        vx += ax * dt_s
        vy += ay * dt_s
        vz += az * dt_s
        self.vel = [vx, vy, vz]
        self.x += vx * dt_s
        self.y += vy * dt_s
        self.z += vz * dt_s


class PositionController:
    """Cascaded position/velocity -> attitude controller (the emulated autopilot's outer loops).

    Position error gives a velocity demand (plus an optional feed-forward), limited to max speed and,
    for a position without a feed-forward, to what can still be stopped within the remaining distance;
    velocity error (PI, with drag feed-forward) gives an acceleration, turned into tilt angles in the
    heading frame; altitude error gives the vertical-speed command. Yaw is held at yaw_sp_rad.
    """

    __slots__ = ("af", "brake2", "ix", "iy", "yaw_sp_rad")

    def __init__(self, airframe: Airframe, yaw_sp_rad: float = 0.0) -> None:
        self.af = airframe
        self.brake2 = GRAVITY_MPS2 * math.tan(airframe.max_tilt_rad)   # 2 x half the tilt-limited deceleration
        self.ix = 0.0
        self.iy = 0.0
        self.yaw_sp_rad = yaw_sp_rad

    def command(self, model: QuadModel, pos_sp: FloatArray | None, vel_ff: FloatArray | None,
                dt_s: float) -> AttitudeCommand:
        """Attitude command following pos_sp (None: velocity only) with vel_ff (None: zero)."""
        return self.command_from(model.pos, model.vel, model.yaw, pos_sp, vel_ff, dt_s)

    def command_from(self, pos: tuple[float, float, float] | list[float], vel: tuple[float, float, float] | list[float],
                     yaw: float, pos_sp: FloatArray | None, vel_ff: FloatArray | None,
                     dt_s: float) -> AttitudeCommand:
        """The same from a raw state (ENU position, velocity, yaw): used by hil_bridge's autopilot."""
        af = self.af
        px, py, pz = pos
        vx, vy, _ = vel
        # NaN axes of a setpoint are not commanded (MAVLink type_mask per axis): no feed-forward, no pull
        fx, fy, fz = (0.0, 0.0, 0.0) if vel_ff is None else (_or0(vel_ff[0]), _or0(vel_ff[1]), _or0(vel_ff[2]))
        limit = af.max_speed_mps
        if pos_sp is not None:
            if isinstance(pos_sp, np.ndarray):
                x_sp, y_sp, z_sp = pos_sp.tolist()
            else:
                x_sp, y_sp, z_sp = float(pos_sp[0]), float(pos_sp[1]), float(pos_sp[2])
            if math.isfinite(x_sp) and math.isfinite(y_sp):
                kp = af.pos_gain_per_s
                ex, ey = x_sp - px, y_sp - py
                fx += kp * ex
                fy += kp * ey
                # a bare position: never faster than can be stopped within the distance left at half the
                # tilt-limited deceleration; with a feed-forward the sender paces the motion (as PX4 and
                # ArduCopter follow a position + velocity target), and only max speed bounds it
                if vel_ff is None:
                    limit = min(limit, math.sqrt(self.brake2 * math.hypot(ex, ey)) + 0.1)
            if math.isfinite(z_sp):
                fz += af.alt_gain_per_s * (z_sp - pz)
        speed = math.hypot(fx, fy)
        if speed > limit:
            fx *= limit / speed
            fy *= limit / speed
        ex, ey = fx - vx, fy - vy
        self.ix = _clip(self.ix + ex * dt_s, 1.0)
        self.iy = _clip(self.iy + ey * dt_s, 1.0)
        ki, kv, drag = af.vel_integral_per_s2, af.vel_gain_per_s, af.linear_drag_per_s
        ax = kv * ex + ki * self.ix + drag * fx
        ay = kv * ey + ki * self.iy + drag * fy
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = cy * ax + sy * ay
        a_left = -sy * ax + cy * ay
        pitch = math.atan2(a_fwd, GRAVITY_MPS2)
        roll = math.atan2(-a_left * math.cos(pitch), GRAVITY_MPS2)
        yaw_rate = 2.0 * math.remainder(self.yaw_sp_rad - yaw, math.tau)
        return AttitudeCommand(roll, pitch, fz, yaw_rate)
