"""A flight log that cannot be written (a full disk: /dev/full) warns, says so in a STATUSTEXT, counts what it
drops and keeps memory bounded while the vehicle flies on; the stop names the log."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from companion.service import Reason
from companion.service.flightlog import MAX_PENDING, FlightLog, FlightLogError
from tests.autopilot_helpers import PX4_OFFBOARD, Autopilot, config

FULL = "/dev/full"
needs_dev_full = pytest.mark.skipif(not Path(FULL).exists(), reason="no /dev/full")


@needs_dev_full
def test_a_full_disk_warns_and_the_vehicle_flies_on(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    ap = Autopilot(config(tmp_path, **{"log.path": FULL}))
    ap.heartbeat(PX4_OFFBOARD)
    with caplog.at_level(logging.INFO, logger="companion"):
        for _ in range(70):                          # more than a batch: the writer is woken
            ap.step()
        assert ap.svc.flightlog.failed.wait(5.0)
        for _ in range(5):
            ap.step()
    assert ap.svc.reason is Reason.OK and ap.svc.flightlog.dropped >= 1    # (however the writer's batches fell)
    assert "flight log /dev/full cannot be written (No space left on device)" in caplog.text
    assert [m for m in ap.sent("STATUSTEXT") if "flight log write failed" in m.text]
    assert len(ap.sent("SET_POSITION_TARGET_LOCAL_NED")) >= 75
    with pytest.raises(FlightLogError, match=r"flight log /dev/full: .* not written .*No space left on device"):
        ap.svc.close()
    assert ap.svc.flightlog.dropped >= 75           # at the close nothing was written: every tick's record counted


@needs_dev_full
def test_records_waiting_for_a_failing_writer_stay_bounded() -> None:
    fl = FlightLog(FULL, 10_000_000, 1)
    for i in range(3 * MAX_PENDING):
        fl.write({"t_s": float(i), "x": [1.0] * 50})
        assert len(fl._lines) <= MAX_PENDING
    with pytest.raises(FlightLogError, match="/dev/full"):
        fl.close()
    assert fl.dropped == 3 * MAX_PENDING


def test_a_log_that_writes_closes_quietly(tmp_path: Path) -> None:
    fl = FlightLog(tmp_path / "f.jsonl", 10_000_000, 1)
    fl.write({"t_s": 1.0})
    fl.close()
    assert fl.dropped == 0 and (tmp_path / "f.jsonl").read_text() == '{"t_s":1.0}\n'
