"""The emulated autopilot's inner loops, once, on Python floats (design.md: one vehicle model).

Below the shared position -> velocity -> attitude cascade (companion.vehicle.model.PositionController)
the AR.Drone-style firmware runs, every physics step:
  tilt limit, attitude error -> body-rate setpoint (ATTITUDE_GAIN_PER_S), or for a body-rate command the
  tilt limit's pull back (`pull_back`); vertical-speed error -> collective thrust with tilt compensation
  down to MIN_COS_TILT (`collective_n`, gain vz_gain_per_s of the airframe); rate error -> torque
  (RATE_GAIN_PER_S); the mixer turns collective + torques into motor thrusts, attitude first when the
  motors saturate (`Mixer.allocate`).
hil_bridge's firmware, the fast harness's QuadModel (its vertical-speed loop) and the harness's rate
vehicle fly these; companion.vehicle.batched mirrors each one on (B, ...) tensors for training, and
tests/test_vehicle.py holds the two forms equal. Scalar on purpose: at one vehicle, 240 Hz, a few float
operations cost far less than numpy's per-call overhead.
Limits are arguments, not airframe reads: the bridge serves them as parameters (ARD_TILT_MAX, ...).
Clipping follows min/max: a NaN command clips to +limit (the bridge's inputs are finite; its MAVLink face
rejects non-finite setpoints).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.vehicle.airframe import GRAVITY_MPS2, Airframe, mixer_matrix

ATTITUDE_GAIN_PER_S = 7.0   # attitude error -> rate demand; higher overshoots the tilt limit through the motor lag
RATE_GAIN_PER_S = 40.0      # rate error -> angular acceleration
MIN_COS_TILT = 0.3          # the collective's tilt compensation 1 / cos(roll) cos(pitch) stops here

Vec3 = tuple[float, float, float]


def clip(v: float, limit: float) -> float:
    """v within [-limit, limit], as max(-limit, min(limit, v)) (NaN -> limit), without the builtins' call cost."""
    c = v if v < limit else limit
    return c if c > -limit else -limit


def attitude_rates(roll_cmd_rad: float, pitch_cmd_rad: float, roll_rad: float, pitch_rad: float,
                   tilt_max_rad: float) -> tuple[float, float]:
    """Roll and pitch rate setpoints (rad/s) from tilt commands limited to tilt_max_rad: P on the angle error."""
    k = ATTITUDE_GAIN_PER_S
    return (k * (clip(roll_cmd_rad, tilt_max_rad) - roll_rad), k * (clip(pitch_cmd_rad, tilt_max_rad) - pitch_rad))


def pull_back(rate_cmd_rad_s: float, angle_rad: float, tilt_max_rad: float) -> float:
    """A body-rate command about one tilt axis under the tilt limit: one that would tilt further past it
    becomes the attitude loop's pull back to the limit; otherwise it passes unchanged."""
    if abs(angle_rad) >= tilt_max_rad and rate_cmd_rad_s * angle_rad > 0:
        return ATTITUDE_GAIN_PER_S * (math.copysign(tilt_max_rad, angle_rad) - angle_rad)
    return rate_cmd_rad_s


def collective_n(vz_cmd_mps: float, vz_mps: float, cos_tilt: float, af: Airframe, vz_max_mps: float) -> float:
    """Collective thrust (N) of the vertical-speed loop: m (g + k (vz_c - vz)) / max(cos tilt, MIN_COS_TILT),
    vz_c the command limited to vz_max_mps, the result within [0, max thrust]."""
    floor = MIN_COS_TILT
    t = af.mass_kg * (GRAVITY_MPS2 + af.vz_gain_per_s * (clip(vz_cmd_mps, vz_max_mps) - vz_mps)) / (
        floor if floor > cos_tilt else cos_tilt)      # max(cos_tilt, floor), NaN passing as max lets it
    top = af.max_thrust_n
    return 0.0 if t < 0.0 else top if t > top else t


def rate_torque_nm(inertia_kgm2: Vec3, rates_sp_rad_s: Sequence[float], rates_rad_s: Sequence[float]) -> Vec3:
    """Body torques (N m) of the rate loop: inertia x RATE_GAIN_PER_S x rate error, per axis."""
    ix, iy, iz = inertia_kgm2
    k = RATE_GAIN_PER_S
    return (ix * k * (rates_sp_rad_s[0] - rates_rad_s[0]), iy * k * (rates_sp_rad_s[1] - rates_rad_s[1]),
            iz * k * (rates_sp_rad_s[2] - rates_rad_s[2]))


Rows4 = tuple[tuple[float, float, float, float], ...]


@dataclass(frozen=True, slots=True)
class Mixer:
    """The airframe's mixer (airframe.mixer_matrix) and its inverse, row by row, with the motors' range."""

    mix_rows: Rows4       # motor thrusts -> (collective, roll, pitch, yaw torque)
    unmix_rows: Rows4     # (collective, torques) -> motor thrusts
    max_per_motor_n: float
    max_collective_n: float

    @classmethod
    def of(cls, af: Airframe) -> Mixer:
        mix = np.array(mixer_matrix(af), dtype=np.float64)

        def rows(a: np.ndarray) -> Rows4:
            return tuple((float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in a.tolist())

        return cls(rows(mix), rows(np.linalg.inv(mix)), af.max_thrust_per_motor_n, af.max_thrust_n)

    def allocate(self, collective_n: float, torque_nm: Sequence[float]) -> list[float]:
        """Motor thrust commands (N) for a collective (clipped to [0, max]) and body torques, within [0, max].

        Attitude keeps priority when motors saturate: the collective part is shifted down (or up) so the
        torque differences survive, and only if they alone exceed the range are they scaled about the mean.
        """
        top_c = self.max_collective_n
        c = 0.0 if collective_n < 0.0 else collective_n        # min(max(collective, 0), max), inline
        c = top_c if top_c < c else c
        tx, ty, tz = torque_nm
        (a0, b0, d0, e0), (a1, b1, d1, e1), (a2, b2, d2, e2), (a3, b3, d3, e3) = self.unmix_rows
        cmd = [a0 * c + b0 * tx + d0 * ty + e0 * tz, a1 * c + b1 * tx + d1 * ty + e1 * tz,
               a2 * c + b2 * tx + d2 * ty + e2 * tz, a3 * c + b3 * tx + d3 * ty + e3 * tz]
        top = self.max_per_motor_n
        hi, lo = max(cmd), min(cmd)
        if hi - lo > top:                       # the torques alone do not fit: scale them
            mean = sum(cmd) / 4.0
            scale = top / (hi - lo)
            cmd = [mean + (m - mean) * scale for m in cmd]
            hi, lo = max(cmd), min(cmd)
        shift = hi - top if hi > top else lo if lo < 0.0 else 0.0
        # min(max(m - shift, 0.0), top) per motor, as the builtins compare (a NaN passes), without their calls
        m0, m1, m2, m3 = cmd[0] - shift, cmd[1] - shift, cmd[2] - shift, cmd[3] - shift
        m0, m1, m2, m3 = (0.0 if m0 < 0.0 else m0), (0.0 if m1 < 0.0 else m1), (0.0 if m2 < 0.0 else m2), \
            (0.0 if m3 < 0.0 else m3)
        return [top if top < m0 else m0, top if top < m1 else m1, top if top < m2 else m2, top if top < m3 else m3]

    def wrench(self, thrusts_n: Sequence[float]) -> tuple[float, float, float, float]:
        """(collective N, roll, pitch, yaw torque N m) that motor thrusts make: the mixer's forward map."""
        t1, t2, t3, t4 = thrusts_n
        (a0, b0, c0, d0), (a1, b1, c1, d1), (a2, b2, c2, d2), (a3, b3, c3, d3) = self.mix_rows
        return (a0 * t1 + b0 * t2 + c0 * t3 + d0 * t4, a1 * t1 + b1 * t2 + c1 * t3 + d1 * t4,
                a2 * t1 + b2 * t2 + c2 * t3 + d2 * t4, a3 * t1 + b3 * t2 + c3 * t3 + d3 * t4)
