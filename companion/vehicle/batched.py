"""Reduced dynamics of hil_bridge's closed loop under body-rate + vertical-speed commands, batched in torch.

What the GNN's command goes through on the bridge: the service's vertical-speed loop turns the
climb command into a collective thrust once per tick (`climb_thrust_n`, shared with the service); the emulated
firmware keeps the tilt limit (a rate that would push past it becomes a pull back), its rate loop
turns rate error into torque (yaw rate held at zero), the same mixer allocates motor
thrusts (attitude first when they saturate); the motors lag their commands (first order, the bridge's
discrete form); thrust along body z, linear drag on the centre of mass, gravity; rigid-body rates
with the gyroscopic term, attitude from ZYX Euler kinematics.
Frames: world ENU, body FLU; positive pitch tilts the thrust forward (as the fast harness).
The firmware's loops are companion.vehicle.loops' (gains, cos floor, mixer), mirrored here on (B, ...)
tensors function by function; tests/test_vehicle.py holds each equal to its scalar form, and
tests/test_learning_dynamics.py bounds the trajectories' difference from the bridge's PyBullet flight.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from companion.vehicle.airframe import GRAVITY_MPS2, Airframe
from companion.vehicle.loops import ATTITUDE_GAIN_PER_S, MIN_COS_TILT, RATE_GAIN_PER_S, Mixer

Tensor = torch.Tensor


def climb_thrust_n(climb_cmd_mps: Tensor, vz_mps: Tensor, cos_tilt: Tensor, af: Airframe) -> Tensor:
    """Collective thrust (N) from the vertical-speed loop: m (g + k (vz_c - vz)) / cos(tilt), clipped
    (loops.collective_n at the airframe's vz limit).

    The service runs it every tick on the GNN's climb command; the simulator once per control tick.
    """
    vz_c = climb_cmd_mps.clamp(-af.max_vz_mps, af.max_vz_mps)
    t: Tensor = af.mass_kg * (GRAVITY_MPS2 + af.vz_gain_per_s * (vz_c - vz_mps)) / cos_tilt.clamp_min(MIN_COS_TILT)
    return t.clamp(0.0, af.max_thrust_n)


def attitude_rates(att_cmd_rad: Tensor, att_rad: Tensor, tilt_max_rad: float) -> Tensor:
    """Roll/pitch rate setpoints (B, 2) from tilt commands (B, 2) limited to tilt_max_rad (loops.attitude_rates)."""
    return ATTITUDE_GAIN_PER_S * (att_cmd_rad.clamp(-tilt_max_rad, tilt_max_rad) - att_rad)


def pull_back(rate_cmd_rad_s: Tensor, att_rad: Tensor, tilt_max_rad: float) -> Tensor:
    """Roll/pitch rate commands (B, 2) under the tilt limit (loops.pull_back) at roll/pitch att_rad (B, 2)."""
    outward = (att_rad.abs() >= tilt_max_rad) & (rate_cmd_rad_s * att_rad > 0)
    return torch.where(outward, ATTITUDE_GAIN_PER_S * (torch.sign(att_rad) * tilt_max_rad - att_rad), rate_cmd_rad_s)


def rate_torque_nm(inertia_kgm2: Tensor, rates_sp_rad_s: Tensor, rates_rad_s: Tensor) -> Tensor:
    """Body torques (B, 3) of the rate loop (loops.rate_torque_nm); inertia (3,)."""
    return inertia_kgm2 * RATE_GAIN_PER_S * (rates_sp_rad_s - rates_rad_s)


@dataclass(slots=True)
class RateState:
    """B vehicles: pos/vel (B, 3) ENU, att (B, 3) roll/pitch/yaw, omega (B, 3) body FLU rates,
    motors (B, 4) the lagged motor thrusts (N)."""

    pos: Tensor
    vel: Tensor
    att: Tensor
    omega: Tensor
    motors: Tensor

    @classmethod
    def hover(cls, pos: Tensor, af: Airframe, yaw: Tensor | None = None) -> RateState:
        b = pos.shape[0]
        z = torch.zeros(b, dtype=pos.dtype, device=pos.device)
        att = torch.stack([z, z, z if yaw is None else yaw.to(pos.dtype)], dim=-1)
        return cls(pos.clone(), torch.zeros_like(pos), att, torch.zeros(b, 3, dtype=pos.dtype, device=pos.device),
                   torch.full((b, 4), af.mass_kg * GRAVITY_MPS2 / 4.0, dtype=pos.dtype, device=pos.device))

    def select(self, keep: Tensor, other: RateState) -> RateState:
        """Rows from self where keep (B,) is true, else from other (freezes finished members)."""
        k = keep[:, None]
        return RateState(torch.where(k, self.pos, other.pos), torch.where(k, self.vel, other.vel),
                         torch.where(k, self.att, other.att), torch.where(k, self.omega, other.omega),
                         torch.where(k, self.motors, other.motors))


def thrust_for(s: RateState, climb_cmd: Tensor, af: Airframe) -> Tensor:
    """The vertical-speed loop's collective (B,) N for climb commands (B,) m/s in state s."""
    cos_tilt = torch.cos(s.att[:, 0]) * torch.cos(s.att[:, 1])
    return climb_thrust_n(climb_cmd, s.vel[:, 2], cos_tilt, af)


@functools.cache
def _constants(af: Airframe, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """loops.Mixer's matrix and inverse (both transposed for row vectors) and the inertia: built once per device,
    not every step."""
    mixer = Mixer.of(af)
    mix = torch.tensor(mixer.mix_rows, dtype=torch.float64, device="cpu")
    # the inverse transposed in row-major memory, the layout torch.linalg.inv's column-major result had when it
    # was inverted here: matmul's summation order follows the strides, and the training's numbers stay bit-equal
    unmix_t = torch.tensor(mixer.unmix_rows, dtype=torch.float64, device="cpu").T.contiguous()
    return (mix.T.to(dtype).to(device), unmix_t.to(dtype).to(device),
            torch.tensor(af.inertia_kgm2, dtype=dtype, device=device))


def allocate(collective: Tensor, torque: Tensor, af: Airframe) -> Tensor:
    """Motor commands (B, 4) for collectives (B,) and torques (B, 3) as loops.Mixer.allocate: attitude first,
    torques scaled only if they alone exceed the range, collective shifted to fit [0, max]."""
    unmix_t = _constants(af, torque.dtype, torque.device)[1]
    u: Tensor = torch.cat([collective.clamp(0.0, af.max_thrust_n)[:, None], torque], dim=1) @ unmix_t
    top = af.max_thrust_per_motor_n
    hi, lo = u.max(dim=1, keepdim=True).values, u.min(dim=1, keepdim=True).values
    mean = u.mean(dim=1, keepdim=True)
    span = hi - lo
    scale = torch.where(span > top, top / span.clamp_min(1e-12), torch.ones_like(span))
    u = mean + (u - mean) * scale
    hi, lo = u.max(dim=1, keepdim=True).values, u.min(dim=1, keepdim=True).values
    shift = torch.where(hi > top, hi - top, torch.where(lo < 0, lo, torch.zeros_like(lo)))
    return (u - shift).clamp(0.0, top)


def step(s: RateState, rate_cmd: Tensor, thrust_cmd_n: Tensor, af: Airframe, dt_s: float) -> RateState:
    """Advance dt_s under body roll/pitch rate commands (B, 2) rad/s and a collective command (B,) N."""
    roll, pitch, yaw = s.att[:, 0], s.att[:, 1], s.att[:, 2]
    rate_sp = pull_back(rate_cmd, s.att[:, :2], af.max_tilt_rad)
    rate_sp = torch.cat([rate_sp, torch.zeros_like(rate_sp[:, :1])], dim=1)     # yaw rate held at zero
    mix_t, _, inertia = _constants(af, s.omega.dtype, s.omega.device)
    torque_cmd = rate_torque_nm(inertia, rate_sp, s.omega)
    alpha = dt_s / (af.motor_time_constant_s + dt_s)
    motors = s.motors + (allocate(thrust_cmd_n, torque_cmd, af) - s.motors) * alpha
    wrench = motors @ mix_t                                                     # (B, 4) total, tx, ty, tz
    w = s.omega
    gyro = torch.linalg.cross(w, w * inertia)
    omega = w + (wrench[:, 1:] - gyro) / inertia * dt_s
    p, q, r = omega[:, 0], omega[:, 1], omega[:, 2]
    cr, sr, cp, sp = torch.cos(roll), torch.sin(roll), torch.cos(pitch), torch.sin(pitch)
    d_roll = p + (q * sr + r * cr) * torch.tan(pitch)
    d_pitch = q * cr - r * sr
    d_yaw = (q * sr + r * cr) / cp
    att = torch.stack([roll + d_roll * dt_s, pitch + d_pitch * dt_s, yaw + d_yaw * dt_s], dim=-1)
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    a = wrench[:, 0] / af.mass_kg
    bx, by = cr * sp, -sr
    acc = torch.stack([a * (cy * bx - sy * by), a * (sy * bx + cy * by), a * cr * cp - GRAVITY_MPS2],
                      dim=-1) - af.linear_drag_per_s * s.vel
    vel = s.vel + acc * dt_s
    return RateState(s.pos + vel * dt_s, vel, att, omega, motors)
