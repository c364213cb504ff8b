"""The recorder: the flight log (companion.service.flightlog: a tick record per planned tick, a hold record per tick
that did not plan), the service's counters, and the telemetry feed of planned ticks and status changes.

A planned tick is recorded once its setpoint is on its way, so formatting the record never delays it; the
flight log's own thread writes the lines (companion.service.flightlog).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import ServiceConfig
from companion.core.state import FloatArray, Setpoint, VehicleState
from companion.core.wire import PeerState
from companion.service.decision import Reason
from companion.service.flightlog import FlightLog, hold_record, tick_record
from companion.service.pilot import PlanInputs

COMPUTE_SAMPLES = 4096      # planner timings kept (the latest): bounded whatever the uptime
IDLE_LOG_EVERY_S = 1.0      # waiting on the ground for hours must not rotate flights away


@dataclass
class Stats:
    ticks: int = 0
    sent: int = 0
    failsafes: dict[str, int] = field(default_factory=dict)
    compute_us: deque[float] = field(default_factory=lambda: deque(maxlen=COMPUTE_SAMPLES))


class Recorder:
    """One service run's flight log, counters and telemetry (None: telemetry off)."""

    def __init__(self, cfg: ServiceConfig, planner_spec: dict[str, Any]) -> None:
        self.flightlog = FlightLog(cfg.log.path, cfg.log.max_bytes, cfg.log.backups)
        self.stats = Stats()
        self.planner_spec = planner_spec
        self.telemetry: Any = None
        self._idle_logged_t = -math.inf

    def planned(self, t: float, inputs: PlanInputs, sp: Setpoint) -> None:
        """A tick whose planner setpoint went out."""
        spec, i = self.planner_spec, inputs
        self.flightlog.write(tick_record(t, spec, i.state, i.obstacles, i.goal_m, i.prev, sp, "ok",
                                                 i.compute_us, i.planner_state))
        if self.telemetry is not None:
            self.telemetry.tick(t, i.state, i.obstacles, sp, "ok")

    def held(self, t: float, reason: Reason, state: VehicleState, pos_m: FloatArray, vel_mps: FloatArray,
             mode: str | None) -> None:
        """A tick that did not plan: why, and what was sent (mode None: nothing)."""
        self.flightlog.write(hold_record(t, reason.value, state, pos_m, vel_mps, mode))

    def share(self, t: float, state: VehicleState, pos_fleet_m: tuple[float, float, float], intent_mps: FloatArray,
              radius_m: float, yields: bool) -> None:
        """A fleet's state message (every tick): position (in the fleet's frame), intent, hull, whether it yields."""
        if self.telemetry is not None:
            v = intent_mps.tolist()
            self.telemetry.share(state, PeerState(t, pos_fleet_m, (v[0], v[1], v[2]), radius_m, yields))

    def idle(self, t: float, state: VehicleState, sent: bool) -> None:
        """Not engaged: a hold record at most every IDLE_LOG_EVERY_S."""
        if t - self._idle_logged_t >= IDLE_LOG_EVERY_S:
            self._idle_logged_t = t
            pos = state.pos_m.copy()
            self.held(t, Reason.NOT_ENGAGED, state, pos, np.zeros(3), "position" if sent else None)

    def failsafe(self, reason: Reason) -> None:
        self.stats.failsafes[reason.value] = self.stats.failsafes.get(reason.value, 0) + 1
        if self.telemetry is not None:
            self.telemetry.status(f"failsafe: {reason.value}")

    def status(self, text: str) -> None:
        if self.telemetry is not None:
            self.telemetry.status(text)

    def close(self) -> None:
        self.flightlog.close()
        if self.telemetry is not None:
            self.telemetry.close()
