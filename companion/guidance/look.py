"""Looking where it goes: with a limited field of view the heading setpoint turns toward the planner's direction
before the vehicle goes that way, no faster than the airframe's yaw rate.

Each planned tick turns the heading held (the yaw field of SET_POSITION_TARGET_LOCAL_NED) toward the
horizontal part of the planner's chosen direction by at most `rate_rad_s` times the time since the last turn
(at most MAX_STEP_S: after a pause the heading does not jump). A direction with less than MIN_HORIZONTAL of
itself horizontal (a climb, a descent, a hover) leaves the heading as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.core.state import FloatArray

MIN_HORIZONTAL = 0.3       # of the planner's unit direction: below it there is no heading to look along
MAX_STEP_S = 0.5           # the longest time one turn is worked out over


def wrap_pi(a_rad: float) -> float:
    """a_rad in [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


def turn_toward(yaw_rad: float, target_rad: float, max_turn_rad: float) -> float:
    """yaw_rad turned toward target_rad the short way round by at most max_turn_rad (>= 0)."""
    err = wrap_pi(target_rad - yaw_rad)
    return wrap_pi(yaw_rad + max(-max_turn_rad, min(max_turn_rad, err)))


@dataclass(slots=True)
class Look:
    """The heading setpoint's turn toward where the planner goes (the module's docstring); `last_t_s`: when
    it last turned."""

    rate_rad_s: float
    tick_s: float
    last_t_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_rad_s) and self.rate_rad_s > 0):
            raise ValueError(f"look: yaw rate {self.rate_rad_s!r} rad/s must be finite and > 0")

    def yaw(self, t_s: float, yaw_rad: float, dir_unit: FloatArray) -> float:
        """The heading (ENU, rad) to hold at t_s, from the one held (yaw_rad) and the planner's direction."""
        dt = self.tick_s if self.last_t_s is None else min(max(t_s - self.last_t_s, 0.0), MAX_STEP_S)
        self.last_t_s = t_s
        x, y = float(dir_unit[0]), float(dir_unit[1])
        if math.hypot(x, y) < MIN_HORIZONTAL:
            return yaw_rad
        return turn_toward(yaw_rad, math.atan2(y, x), self.rate_rad_s * dt)
