"""How the vehicle follows what it is told: the dead time before a velocity command takes effect and the
deceleration it then achieves, which the clearance guard brakes with.

Three sources, each a `Response`:
- configured: [cruise] latency_s and decel_mps2 (0: half the airframe's tilt-limited deceleration);
- read from the autopilot's parameters (`from_params`): PX4's MPC_* and ArduCopter's WPNAV_* / ANGLE_MAX / PSC_*;
- measured in flight (`ResponseMeter`): the delay that best lines the vehicle's velocity up with the velocity
  it was asked for, and the deceleration it reached when asked to slow down a lot.
The guard flies the most conservative of those known (`conservative`: the longest latency, the lowest
deceleration, the strongest position gain) and says which source gave each.

A first-order velocity loop of gain k (an acceleration of k m/s^2 per m/s of velocity error, PX4's
MPC_XY_VEL_P_ACC, ArduCopter's PSC_VELXY_P) stops from v in v / k metres: the same as a dead time of 1 / k
followed by an instant stop, so the loop's time constant is counted as latency.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from companion.core.state import FloatArray
from companion.vehicle.airframe import GRAVITY_MPS2

LINK_LATENCY_S = 0.1           # the link, the estimator and the autopilot's loop period, read-parameter latency's base
# plan braking on half the acceleration the vehicle can reach: the vehicle's acceleration is one budget (its tilt),
# and a stop that also turns spends part of it on turning
BRAKE_FRACTION = 0.5
BRAKE_WINDOW_S = 0.3           # a brake's deceleration is a slope fitted over this long (ResponseMeter)
MAX_BRAKE_TICKS = 250          # a longer brake is judged in parts of this many ticks


@dataclass(frozen=True, slots=True)
class Response:
    """latency_s: seconds before a new velocity command starts to act; decel_mps2: the deceleration then
    achieved; pos_gain_per_s: the autopilot's position loop (velocity per metre of position error), which turns
    a position target into extra velocity. `*_from` names where each value came from."""

    latency_s: float
    decel_mps2: float
    pos_gain_per_s: float = 1.0
    latency_from: str = "configured"
    decel_from: str = "configured"

    def describe(self) -> str:
        return (f"latency {self.latency_s:.2f} s ({self.latency_from}), deceleration {self.decel_mps2:.2f} m/s^2 "
                f"({self.decel_from}), position gain {self.pos_gain_per_s:.2f} /s")


def conservative(*candidates: Response | None) -> Response:
    """The most conservative of the responses given (None: not known): the longest latency, the lowest
    deceleration and the highest position gain, each with its source."""
    known = [c for c in candidates if c is not None]
    if not known:
        raise ValueError("conservative: no response given")
    lat = max(known, key=lambda c: c.latency_s)
    dec = min(known, key=lambda c: c.decel_mps2)
    gain = max(c.pos_gain_per_s for c in known)
    return Response(lat.latency_s, dec.decel_mps2, gain, lat.latency_from, dec.decel_from)


def from_limits(autopilot: str, accel_mps2: float | None, tilt_rad: float | None, vel_gain_per_s: float | None,
                pos_gain_per_s: float | None, jerk_mps3: float | None = None) -> Response | None:
    """The response an autopilot's own limits imply (companion.mavlink.dialect reads them from its parameters),
    None until its acceleration or tilt limit is known.

    Deceleration: half (BRAKE_FRACTION) the lower of the acceleration limit and g tan(tilt limit); latency: the
    link's, plus the velocity loop's time constant (1 / its gain) and the time a jerk limit takes to reach
    that deceleration, where those are known."""
    limits = [a for a in (accel_mps2, None if tilt_rad is None else GRAVITY_MPS2 * math.tan(tilt_rad))
              if a is not None]
    if not limits:
        return None
    decel = BRAKE_FRACTION * min(limits)
    loop_s = 1.0 / vel_gain_per_s if vel_gain_per_s else 0.0
    ramp_s = decel / jerk_mps3 if jerk_mps3 else 0.0
    latency = LINK_LATENCY_S + loop_s + ramp_s
    source = f"read ({autopilot})"
    return Response(latency, decel, pos_gain_per_s or 1.0, source, source)


class ResponseMeter:
    """Measures in flight how the vehicle follows its velocity commands (horizontal components).

    `add(t, commanded, actual)` once a tick, with the velocity the autopilot was asked to fly (the feed-forward
    plus its position loop's pull) and the velocity it reported. `measure()` then gives:
    - latency: the delay L in [0, max_lag_s] that minimises |v(t) - v_cmd(t - L)|^2 over the window (it holds
      the dead time and the loop's time constant together, as the braking model counts them);
    - deceleration: what the vehicle showed it can do. A brake is a run of ticks on which it was asked to be
      at least `brake_gap_mps` slower than it was (a proportional velocity loop answers a small step slowly,
      which is the latency's part, not a limit of the vehicle); each brake's deceleration is the best average
      it held over BRAKE_WINDOW_S, a fitted slope (one tick's velocity difference is mostly the estimate's noise,
      and the brake's first ticks are the latency's), counted only where the vehicle shed at least
      `brake_gap_mps` in it (asked to ease off for half a second, a jerk-limited autopilot has not yet begun).
      Once `min_brakes` brakes were seen, the 95th percentile of theirs, halved (BRAKE_FRACTION) as every
      source is, so that braking leaves the other half for turning: a vehicle asked to slow down that merely
      drifts slower (a position target it approaches at its own pace) says little about how hard it can brake.
    Either is None until the window has enough motion to say (commands varying by at least `min_spread_mps`).
    Bounded: the window keeps `window` ticks.
    """

    __slots__ = ("_act", "_brake", "_brakes", "_cmd", "_t", "brake_gap_mps", "max_lag_s", "min_brakes",
                 "min_spread_mps")

    def __init__(self, window: int = 500, max_lag_s: float = 1.5, brake_gap_mps: float = 0.5,
                 min_brakes: int = 2, min_spread_mps: float = 0.3) -> None:
        self._t: deque[float] = deque(maxlen=window)
        self._cmd: deque[tuple[float, float]] = deque(maxlen=window)
        self._act: deque[tuple[float, float]] = deque(maxlen=window)
        self._brakes: deque[float] = deque(maxlen=window)     # each brake's deceleration, once it ended
        self._brake: list[tuple[float, float]] = []            # the brake going on: (t, speed) per tick
        self.max_lag_s = max_lag_s
        self.brake_gap_mps = brake_gap_mps
        self.min_brakes = min_brakes
        self.min_spread_mps = min_spread_mps

    def reset(self) -> None:
        """A gap in commanding (a hold, a failsafe): the next samples start a new window."""
        self._t.clear()
        self._cmd.clear()
        self._act.clear()
        self._brake = []

    def add(self, t_s: float, commanded_mps: FloatArray, actual_mps: FloatArray) -> None:
        cx, cy = float(commanded_mps[0]), float(commanded_mps[1])
        ax, ay = float(actual_mps[0]), float(actual_mps[1])
        if not all(math.isfinite(v) for v in (t_s, cx, cy, ax, ay)):
            return
        if self._t and not t_s > self._t[-1]:
            return
        braking = False
        if self._t and t_s - self._t[-1] < 0.5:      # asked on the tick before to slow down in earnest
            px, py = self._act[-1]
            speed0 = math.hypot(px, py)
            qx, qy = self._cmd[-1]
            if speed0 > self.brake_gap_mps:
                along = (qx * px + qy * py) / speed0           # the command's speed along the motion
                braking = speed0 - along >= self.brake_gap_mps
                if braking and not self._brake:
                    self._brake.append((self._t[-1], speed0))
        if braking:
            self._brake.append((t_s, math.hypot(ax, ay)))
        if self._brake and (not braking or len(self._brake) >= MAX_BRAKE_TICKS):
            self._end_brake()
        self._t.append(t_s)
        self._cmd.append((cx, cy))
        self._act.append((ax, ay))

    def _end_brake(self) -> None:
        """The brake just over: its steepest deceleration, a least-squares slope of speed over time across any
        BRAKE_WINDOW_S of it (so one noisy tick moves it little), if it lasted that long and the vehicle shed at
        least brake_gap_mps in it: a brake the command called off before the vehicle had begun to answer (a
        jerk-limited autopilot asked to ease off for half a second) shows nothing of how hard it can brake."""
        t = np.array([b[0] for b in self._brake])
        v = np.array([b[1] for b in self._brake])
        self._brake = []
        if float(v[0] - v.min()) < self.brake_gap_mps:
            return
        t = t - t[0]
        end = np.searchsorted(t, t + BRAKE_WINDOW_S - 1e-9)                        # (K,): each window's last + 1
        starts = np.flatnonzero(end < len(t))
        if not len(starts):
            return
        stop = end[starts] + 1
        c = [np.concatenate(([0.0], np.cumsum(x))) for x in (np.ones_like(t), t, v, t * t, t * v)]
        n, st, sv, stt, stv = (x[stop] - x[starts] for x in c)
        slope = (n * stv - st * sv) / (n * stt - st * st)
        self._brakes.append(max(float(-slope.min()), 0.0))

    def measure(self) -> Response | None:
        """The measured response, None until there is enough to measure either value."""
        latency = self._latency()
        decel = self._decel()
        if latency is None and decel is None:
            return None
        return Response(latency if latency is not None else 0.0, decel if decel is not None else math.inf, 0.0,
                        "measured" if latency is not None else "none", "measured" if decel is not None else "none")

    def _latency(self) -> float | None:
        if len(self._t) < 20:
            return None
        t = np.fromiter(self._t, dtype=np.float64)
        cmd = np.array(self._cmd)
        act = np.array(self._act)
        if float(np.ptp(cmd, axis=0).max()) < self.min_spread_mps:
            return None
        lags = np.arange(0.0, self.max_lag_s + 1e-9, 0.02)                       # (L,)
        shifted = t[None, :] - lags[:, None]                                       # (L, T)
        ok = shifted >= t[0]
        cx = np.interp(shifted, t, cmd[:, 0])
        cy = np.interp(shifted, t, cmd[:, 1])
        err = (act[None, :, 0] - cx) ** 2 + (act[None, :, 1] - cy) ** 2           # (L, T)
        n = ok.sum(axis=1)
        mean = np.where(n > 10, (err * ok).sum(axis=1) / np.maximum(n, 1), np.inf)
        best = int(np.argmin(mean))
        return float(lags[best]) if math.isfinite(float(mean[best])) else None

    def _decel(self) -> float | None:
        if len(self._brakes) < self.min_brakes:
            return None
        reached = float(np.quantile(np.fromiter(self._brakes, dtype=np.float64), 0.95))
        return max(BRAKE_FRACTION * reached, 0.05)


def with_source(r: Response, source: str) -> Response:
    """The same response, both values said to come from `source`."""
    return replace(r, latency_from=source, decel_from=source)
