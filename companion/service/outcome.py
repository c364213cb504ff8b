"""What a tick leaves once its sends are out: the decision it sent (`Sent`), made into a fleet's shared
state and the flight log's line (`Outcome.record`, from Service.tick)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from companion.core.state import FloatArray, VehicleState
from companion.guidance.guidance import RATES
from companion.service.decision import FLYING, Decision
from companion.service.flightlog import guard_record, sent_record
from companion.service.fusion import Snapshot, VehicleView
from companion.service.pilot import Pilot, PlanInputs
from companion.service.recorder import Recorder

log = logging.getLogger("companion")


@dataclass(frozen=True, slots=True)
class Sent:
    """What a tick that decided sent, and why: the decision (reason, setpoint, mode, the guidance command),
    what the planner was given, and the snapshot it saw. The flight log's line and a fleet's shared state
    are made from it once the sends are out (Service.tick)."""

    t_s: float
    decision: Decision
    inputs: PlanInputs | None
    snap: Snapshot


class Outcome:
    """A tick's records, made from what it returned once its sends are out: a fleet's shared state first (in
    lockstep every tick shares, a hold where it decided nothing: the peers wait for it), then the flight log's
    line. A record that fails is logged, never raised."""

    def __init__(self, view: VehicleView, pilot: Pilot, recorder: Recorder, lockstep: bool,
                 now: Callable[[], float]) -> None:
        self.view, self.pilot, self.recorder = view, pilot, recorder
        self.lockstep = lockstep
        self.now = now

    def record(self, sent: Sent | None) -> None:
        """The records of a tick that returned `sent` (None: it decided nothing)."""
        steps: list[Callable[[], None]] = []
        if self.pilot.peers is not None and (sent is not None or self.lockstep):
            steps.append(self._share_hold if sent is None else partial(self._shared, sent))
        if sent is not None:
            steps.append(partial(self._recorded, sent))
        for step in steps:
            try:
                step()
            except Exception:
                log.exception("recording the tick failed")

    def _recorded(self, sent: Sent) -> None:
        """The tick in the flight log."""
        t, d, inputs, snap = sent.t_s, sent.decision, sent.inputs, sent.snap
        sp = d.memory.prev
        if d.planned and inputs is not None and sp is not None:
            v = self.view
            mask = None if d.mode == RATES or v.dialect is None else v.dialect.setpoint_mask(d.mode)
            guard = None if d.command is None else guard_record(d.command, self.pilot.guidance.response)
            self.recorder.planned(t, inputs, sp, sent_record(d.mode, d.pos_m, d.vel_mps, mask), guard)
        else:
            self.recorder.held(t, d.reason, snap.state, d.pos_m, d.vel_mps, d.mode)

    def _shared(self, sent: Sent) -> None:
        """A fleet hears where this vehicle is and means to go (and whether it takes its half of an avoidance)."""
        t, d, snap = sent.t_s, sent.decision, sent.snap
        sp = d.memory.prev
        flying = d.planned and d.reason in FLYING and not (sp is not None and sp.arrived)
        intent = self.pilot.intent_mps(snap.state) if flying else np.zeros(3)
        self._share_state(t, snap.state, intent, flying)

    def _share_hold(self) -> None:
        """A lockstep tick that planned nothing (no autopilot heard yet, a failed tick): here, holding."""
        v, t = self.view, self.now()
        self._share_state(t, VehicleState(v.pos_m.copy(), v.vel_mps.copy(), v.yaw_rad, t), np.zeros(3), False)

    def _share_state(self, t: float, state: VehicleState, intent_mps: FloatArray, flying: bool) -> None:
        peers = self.pilot.peers
        assert peers is not None
        self.recorder.share(t, state, peers.to_fleet(state.pos_m), intent_mps, self.pilot.radius_m, flying)
