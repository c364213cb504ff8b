"""Simulation clock: real time, or lockstep with the vehicle's client.

Real time: step k runs no earlier than k * dt / speed wall seconds after start. Lockstep: simulated
time advances as fast as the machine allows but never more than `lead_s` past what the client has
answered. A setpoint stamped with the time_boot_ms of the state it answers is applied at exactly
stamp + lead_s (a fixed, modelled companion latency) and lets the simulation run to that instant,
so while the client computes its answer to the state at t the bridge simulates t .. t + lead_s: both
work at once, and the run is deterministic. Until the first stamped setpoint any message grants
lead_s from now (so arming and takeoff proceed); after it only stamped setpoints do. Every message's
time_boot_ms carries the simulated time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field


@dataclass(slots=True)
class SimClock:
    dt_s: float
    lockstep: bool = False
    lead_s: float = 0.05
    speed: float = 1.0                    # real-time multiple (real-time mode only)
    t_s: float = 0.0
    granted_s: float = 0.0
    _wall0: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        self.granted_s = self.lead_s

    stamped: bool = False            # a stamped setpoint has arrived: only those pace the run now

    def grant(self) -> None:
        """The client spoke (unstamped) at the current simulated time: allow `lead_s` more."""
        if not self.stamped:
            self.granted_s = max(self.granted_s, self.t_s + self.lead_s)

    def grant_stamped(self, stamp_s: float) -> float | None:
        """A setpoint answering the state at stamp_s: the time to apply it, or None if the stamp is foreign."""
        if not self.lockstep or not (self.t_s - 1.0 <= stamp_s <= self.t_s + 1e-6):
            return None
        self.stamped = True
        # time_boot_ms is the step time floored to a millisecond: recover the step it names
        step_t = math.ceil(round(stamp_s * 1000.0) / (self.dt_s * 1000.0) - 1e-9) * self.dt_s
        apply_at = step_t + self.lead_s
        self.granted_s = max(self.granted_s, apply_at)
        return apply_at

    def may_step(self) -> bool:
        if self.lockstep:   # the step at t publishes the state at t, so it may run at t == granted
            return self.t_s <= self.granted_s + 1e-9
        return time.monotonic() - self._wall0 >= (self.t_s + self.dt_s) / self.speed

    def wait_s(self) -> float:
        """How long the loop may block on input before the next step is due (lockstep: until a message)."""
        if self.lockstep:
            return 0.0 if self.may_step() else 0.2
        due = self._wall0 + (self.t_s + self.dt_s) / self.speed
        return max(0.0, due - time.monotonic())

    def advance(self) -> None:
        self.t_s += self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000.0)

    @property
    def time_usec(self) -> int:
        return int(self.t_s * 1e6)
