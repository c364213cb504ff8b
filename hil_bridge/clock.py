"""Simulation clock: real time, or lockstep with the vehicle's client.

Real time: step k runs no earlier than k * dt / speed wall seconds after start. Lockstep: simulated
time advances as fast as the machine allows but never more than `lead_s` past what the client has
answered. A setpoint stamped with the time_boot_ms of the state it answers is applied at exactly
stamp + lead_s (a fixed, modelled companion latency). The bridge notes every state it publishes to
its client (`published`); a step at time T waits only for the answers that apply at or before T, those
to the states published at or before T - lead_s. So while the client computes its answer to the state
at t the bridge simulates t .. t + lead_s: both work at once, and the run is deterministic, because
no answer is ever applied later than its time. The client's other messages (commands) take effect
with the answer they precede (`command_at`). Until the first stamped setpoint any message grants
lead_s from now (so arming and takeoff proceed); after it only stamped setpoints do. Every message's
time_boot_ms carries the simulated time.
"""

from __future__ import annotations

import math
import time
from collections import deque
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
    stamped: bool = False            # a stamped setpoint has arrived: only those pace the run now
    unanswered: deque[float] = field(default_factory=deque)   # when the answers to published states apply
    # simulate the next state period while the client computes; off: never past the newest answer's time, as
    # when the client also reads the bridge on the wall clock (Zenoh's range image), which must not fall behind
    overlap: bool = True

    def __post_init__(self) -> None:
        self.granted_s = self.lead_s

    def apply_time(self, stamp_s: float) -> float:
        """When the answer to the state stamped stamp_s applies: that state's step + lead_s.

        time_boot_ms is the step time floored to a millisecond, so the step it names is recovered first;
        the published states and the answers go through this one computation, so they agree to the bit.
        """
        step_t = math.ceil(round(stamp_s * 1000.0) / (self.dt_s * 1000.0) - 1e-9) * self.dt_s
        return step_t + self.lead_s

    def published(self, t_s: float) -> float | None:
        """The state at t_s went out to the lockstep client: no step past its answer's time (returned) runs
        without it."""
        if not self.lockstep:
            return None
        pending = self.unanswered
        at = self.apply_time(math.floor(t_s * 1000.0) / 1000.0)
        pending.append(at)
        while not self.stamped and pending[0] < t_s - 1.0:   # older than any stamp grant_stamped takes
            pending.popleft()
        return at

    def grant(self) -> None:
        """The client spoke (unstamped) at the current simulated time: allow `lead_s` more."""
        if not self.stamped:
            self.granted_s = max(self.granted_s, self.t_s + self.lead_s)

    def grant_stamped(self, stamp_s: float) -> float | None:
        """A setpoint answering the state at stamp_s: the time to apply it, or None if the stamp is foreign."""
        if not self.lockstep or not (self.t_s - 1.0 <= stamp_s <= self.t_s + 1e-6):
            return None
        self.stamped = True
        apply_at = self.apply_time(stamp_s)
        self.granted_s = max(self.granted_s, apply_at)
        pending = self.unanswered
        while pending and pending[0] <= apply_at + 1e-12:    # an answer stands for every state before it too
            pending.popleft()
        return apply_at

    def command_at(self, next_state_s: float) -> float:
        """When a stamped-lockstep client's unstamped message (a command) takes effect: with the next setpoint
        the client sends after it, whenever the bridge happens to read it.

        That is the answer to the oldest unanswered state, the one the client was computing when it sent
        the command (it sends a tick's commands before the tick's setpoint); with every state answered, the
        answer to the next state the bridge publishes (at the first step at or after `next_state_s`, the
        state stream's next due time), which it cannot have published yet.
        """
        if self.unanswered:
            return self.unanswered[0]
        steps = max(0, math.ceil((next_state_s - 1e-9 - self.t_s) / self.dt_s - 1e-9))
        return self.apply_time(math.floor((self.t_s + steps * self.dt_s) * 1000.0) / 1000.0)

    def may_step(self) -> bool:
        if not self.lockstep:
            return time.monotonic() - self._wall0 >= (self.t_s + self.dt_s) / self.speed
        if not self.stamped:   # the step at t publishes the state at t, so it may run at t == granted
            return self.t_s <= self.granted_s + 1e-9
        if not self.overlap:     # and never past an answer due (the grant before the first stamp may reach further)
            return self.t_s <= self.granted_s + 1e-9 and not (self.unanswered and self.unanswered[0] <= self.t_s + 1e-9)
        # the step at t runs what is due by t (MavlinkFace.apply_due: at <= t + 1e-9), so it waits for every
        # answer due by then; with every state answered, one more lead past the newest answer
        limit = self.unanswered[0] if self.unanswered else self.granted_s + self.lead_s
        return not limit <= self.t_s + 1e-9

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
