"""A tick returns what it sent and why, and the flight log's line and the setpoint on the wire are that
return value: nothing reaches the record by another path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from companion.service.decision import FLYING, Reason
from companion.service.outcome import Sent
from tests.autopilot_helpers import PX4_OFFBOARD, PX4_POSCTL, Autopilot, config


def test_the_tick_returns_what_it_sent_and_the_log_says_the_same(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    for _ in range(5):
        ap.step()
    sent = ap.svc.tick()
    assert isinstance(sent, Sent) and sent.decision.reason in FLYING and sent.inputs is not None
    wire = ap.sent("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert np.allclose([wire.y, wire.x, -wire.z], sent.decision.pos_m, atol=1e-5)   # NED on the wire
    ap.svc.recorder.flightlog.close()
    last = json.loads(Path(tmp_path / "f.jsonl").read_text().splitlines()[-1])
    assert last["reason"] == sent.decision.reason.value == Reason.OK.value
    assert np.allclose(last["sent"]["pos_m"], sent.decision.pos_m)
    assert np.allclose(last["state"]["pos_m"], sent.snap.state.pos_m)


def test_a_tick_that_decides_nothing_returns_none_and_logs_no_tick(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path, lockstep=False))
    ap.heartbeat(PX4_POSCTL)                               # not engaged, not lockstep: idle
    ap.step()
    assert ap.svc.tick() is None
    ap.svc.recorder.flightlog.close()
    text = Path(tmp_path / "f.jsonl").read_text() if (tmp_path / "f.jsonl").exists() else ""
    assert all(json.loads(ln).get("reason") != Reason.OK.value for ln in text.splitlines())
