"""The autopilot's velocity estimate, checked against the motion of its own position estimate.

An autopilot flies its velocity estimate to the velocity it is sent. Where that estimate is biased (PX4 SIH's
EKF2 showed an east velocity 0.25-0.36 m/s rms off the true motion, up to 0.8 m/s, while its position stayed
within 0.3 m of the truth), the vehicle really flies the setpoint less the bias and drifts sideways faster
than the position loop pulls it back. The bias shows in the estimate itself, over the last `window` seconds:

    beta = (integral of v_est dt) / T  -  (p_now - p_then) / T        horizontal, T <= window

and sending v + beta has the vehicle fly v. A window whose beta exceeds JUMP_MPS holds a step in the position
(an estimator reset), not motion: it is dropped and the comparison starts again. Only the part of |beta|
beyond the deadband is sent, at most a maximum ([cruise] bias_window_s, bias_deadband_mps, bias_max_mps): an
estimate that agrees with itself (a healthy EKF, the simulated vehicles) changes nothing.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from companion.core.state import FloatArray, VehicleState

JUMP_MPS = 3.0      # a disagreement this large is a reset of the position estimate, not a bias
MAX_GAP_S = 0.5     # estimates further apart than this start the comparison again


class VelocityBias:
    """The horizontal bias of the velocity estimate over a sliding window, and the correction to send for it."""

    __slots__ = ("deadband", "max", "samples", "sum_vdt", "window")

    def __init__(self, window_s: float, deadband_mps: float, max_mps: float) -> None:
        self.window, self.deadband, self.max = float(window_s), float(deadband_mps), float(max_mps)   # 0: off
        self.samples: deque[tuple[float, float, float, float, float]] = deque()   # (t, x, y, vx dt, vy dt)
        self.sum_vdt = [0.0, 0.0]       # the velocity integrated over the window (every sample but the oldest)

    def reset(self) -> None:
        self.samples.clear()
        self.sum_vdt = [0.0, 0.0]

    def update(self, t_s: float, state: VehicleState) -> None:
        """Fold in one estimate (position and velocity at t_s); a gap longer than MAX_GAP_S starts again."""
        if self.window <= 0:
            return
        px, py = float(state.pos_m[0]), float(state.pos_m[1])
        vx, vy = float(state.vel_mps[0]), float(state.vel_mps[1])
        q = self.samples
        dt = t_s - q[-1][0] if q else 0.0
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(vx) and math.isfinite(vy)) \
                or (q and not 0.0 < dt <= MAX_GAP_S):
            self.reset()
            dt = 0.0
        q.append((t_s, px, py, vx * dt, vy * dt))
        s = self.sum_vdt
        s[0] += vx * dt
        s[1] += vy * dt
        while len(q) > 2 and t_s - q[1][0] >= self.window:     # keep a full window, no more
            q.popleft()
            s[0] -= q[0][3]          # the new oldest sample's step now lies before the window
            s[1] -= q[0][4]
        bx, by = self.bias()
        if math.hypot(bx, by) > JUMP_MPS:
            self.reset()

    def bias(self) -> tuple[float, float]:
        """The estimate's velocity less its position's rate over the window (0 before a window's worth)."""
        q = self.samples
        if len(q) < 2:
            return 0.0, 0.0
        span = q[-1][0] - q[0][0]
        if span < 0.5 * self.window:
            return 0.0, 0.0
        s = self.sum_vdt
        return (s[0] - (q[-1][1] - q[0][1])) / span, (s[1] - (q[-1][2] - q[0][2])) / span

    def correction(self) -> FloatArray | None:
        """(3,) to add to a velocity setpoint: the bias beyond the deadband, at most the maximum; None within it."""
        bx, by = self.bias()
        n = math.hypot(bx, by)
        excess = min(n - self.deadband, self.max)
        if n <= 0.0 or excess <= 0.0:
            return None
        return np.array([bx * excess / n, by * excess / n, 0.0])
