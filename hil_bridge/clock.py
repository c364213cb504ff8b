"""Simulation clock: real time, or lockstep with the vehicle's client.

Real time: step k runs no earlier than k * dt / speed wall seconds after start. Lockstep: simulated
time advances as fast as the machine allows but never more than `lead_s` past the simulated time of
the client's latest message, so a client that reacts to each state message gets a deterministic run
that is as fast as both sides can go. Every message's time_boot_ms carries the simulated time.
"""

from __future__ import annotations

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

    def grant(self) -> None:
        """The client spoke at the current simulated time: allow `lead_s` more."""
        self.granted_s = max(self.granted_s, self.t_s + self.lead_s)

    def may_step(self) -> bool:
        if self.lockstep:
            return self.t_s + self.dt_s <= self.granted_s + 1e-12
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
