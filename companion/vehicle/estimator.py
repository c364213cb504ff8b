"""The autopilot's state estimate: the truth plus a slowly drifting bias and a little white noise.

A real autopilot flies its estimator's output (PX4's EKF2, ArduPilot's EKF3), not the truth: GPS and
barometer errors make the local position wander by tens of centimetres in flight (PX4's SIH, flown beside
its ground truth, showed 0.36-0.65 m), and the outputs carry a little noise. The model, per axis:

    r_{k+1} = phi r_k + s sqrt(1 - phi^2) n_k,  phi = exp(-dt / tau)        a random walk, bounded
    bias_{k+1} = bias_k + (r_{k+1} - bias_k) dt / (smooth + dt),  |r|, |bias| <= bias_max
    pos_est = pos + bias + noise_m n',   vel_est = vel + noise_mps n''

a first-order Gauss-Markov random walk r (correlation time `drift_tau_s`) smoothed by a first-order lag
(`drift_smooth_s`: an EKF's error wanders smoothly, it does not jump from one output to the next), scaled so
the bias's stationary spread is `drift_m` horizontally and `drift_z_m` vertically, clipped at `drift_max_m`,
starting at zero where the estimator starts (the local frame's origin is where it was initialised, as EKF2
sets it); plus white noise; n, n', n'' standard normal draws. The velocity carries no share of the drift: an
EKF's velocity is fused from GPS velocity and the IMU and stays unbiased while its position wanders.

Draws come from numpy's PCG64 seeded by (seed, vehicle index), in blocks, so a flight is a function of its
seed: the same seed flies the same estimate error, to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.fields import Checked, bounded

_BLOCK = 2048          # steps drawn at once (9 normals a step)
_STREAM = 0x45_53_54   # keeps these draws apart from anything else seeded with the scenario seed


@dataclass(frozen=True, slots=True)
class EstimatorConfig(Checked):
    """The estimate's error (SI units); all zero is the truth."""

    WHERE = "estimator"

    drift_m: float = bounded(0.2, 0, 10, unit="m")          # stationary spread of the horizontal drift, per axis
    drift_z_m: float = bounded(0.1, 0, 10, unit="m")        # of the vertical drift
    drift_tau_s: float = bounded(20.0, 0.1, 1e5, unit="s")  # its correlation time
    drift_smooth_s: float = bounded(2.0, 0, 1e4, unit="s")  # the lag that smooths it
    drift_max_m: float = bounded(0.5, 0, 50, unit="m")      # never further from the truth than this, per axis
    noise_m: float = bounded(0.01, 0, 5, unit="m")         # white noise on the position estimate
    noise_mps: float = bounded(0.01, 0, 5, unit="m/s")     # white noise on the velocity estimate

    @property
    def is_truth(self) -> bool:
        return not (self.drift_m or self.drift_z_m or self.noise_m or self.noise_mps)


class Estimator:
    """One vehicle's estimate, advanced once per physics step by `step`."""

    __slots__ = ("_draws", "_i", "_raw", "_rng", "bias", "cfg", "lag", "phi", "sig_xy", "sig_z")

    def __init__(self, cfg: EstimatorConfig, dt_s: float, seed: int | None, index: int = 0) -> None:
        self.cfg = cfg
        self.phi = math.exp(-dt_s / cfg.drift_tau_s)
        self.lag = dt_s / (cfg.drift_smooth_s + dt_s)
        # the lag takes tau / (tau + smooth) of the walk's variance: the walk is wider so the bias spreads drift_m
        k = math.sqrt(max(0.0, 1.0 - self.phi * self.phi) * (cfg.drift_tau_s + cfg.drift_smooth_s) / cfg.drift_tau_s)
        self.sig_xy, self.sig_z = cfg.drift_m * k, cfg.drift_z_m * k
        self._raw = [0.0, 0.0, 0.0]
        self.bias = [0.0, 0.0, 0.0]
        self._rng = np.random.default_rng([_STREAM, 0 if seed is None else int(seed) & 0xFFFF_FFFF, index])
        self._draws: list[list[float]] = []
        self._i = 0

    def step(self, pos: tuple[float, float, float], vel: tuple[float, float, float]
             ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The estimate (position, velocity) for the truth this step, the drift moved on by one step."""
        if self._i >= len(self._draws):
            self._draws = self._rng.standard_normal((_BLOCK, 9)).tolist()
            self._i = 0
        d = self._draws[self._i]
        self._i += 1
        cfg, phi, r, b, lag = self.cfg, self.phi, self._raw, self.bias, self.lag
        top = cfg.drift_max_m
        rx = min(max(phi * r[0] + self.sig_xy * d[0], -top), top)
        ry = min(max(phi * r[1] + self.sig_xy * d[1], -top), top)
        rz = min(max(phi * r[2] + self.sig_z * d[2], -top), top)
        self._raw = [rx, ry, rz]
        bx, by, bz = b[0] + (rx - b[0]) * lag, b[1] + (ry - b[1]) * lag, b[2] + (rz - b[2]) * lag
        self.bias = [bx, by, bz]
        n, nv = cfg.noise_m, cfg.noise_mps
        return ((pos[0] + bx + n * d[3], pos[1] + by + n * d[4], pos[2] + bz + n * d[5]),
                (vel[0] + nv * d[6], vel[1] + nv * d[7], vel[2] + nv * d[8]))
