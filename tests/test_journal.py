"""Logging under systemd (JOURNAL_STREAM): priorities, no own timestamp; STATUS=; the waiting-for-autopilot line."""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.service.journal import AutopilotWait, JournalFormatter, priority, setup_logging, under_journal
from companion.service.sdnotify import Notifier


@given(st.integers(0, 100), st.integers(0, 100))
def test_priority_is_syslog_and_falls_as_the_level_rises(a: int, b: int) -> None:
    lo, hi = sorted((a, b))
    assert priority(lo) >= priority(hi)
    assert priority(a) in (2, 3, 4, 6, 7)


def test_named_levels_map_to_their_syslog_priorities() -> None:
    got = [priority(lvl) for lvl in (logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR, logging.CRITICAL)]
    assert got == [7, 6, 4, 3, 2]


@given(st.text(min_size=1, max_size=40).filter(lambda s: s.strip() != ""))
def test_every_line_of_a_record_carries_the_priority(msg: str) -> None:
    rec = logging.LogRecord("companion", logging.WARNING, __file__, 1, msg, None, None)
    out = JournalFormatter().format(rec)
    assert all(line.startswith("<4>") for line in out.splitlines())
    assert out.startswith("<4>companion: ")


def _journal_env(monkeypatch: pytest.MonkeyPatch, f: object) -> None:
    st_ = os.fstat(f.fileno())  # type: ignore[attr-defined]
    monkeypatch.setenv("JOURNAL_STREAM", f"{st_.st_dev}:{st_.st_ino}")


def test_journal_format_when_journal_stream_is_our_stderr(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    path = tmp_path / "journal.txt"
    try:
        with path.open("w") as f:
            monkeypatch.delenv("JOURNAL_STREAM", raising=False)
            assert not under_journal(f)
            _journal_env(monkeypatch, f)
            assert under_journal(f)
            h = setup_logging(logging.INFO, f)
            logging.getLogger("companion").warning("failsafe %s at t=%.3f", "state_stale", 1.5)
            logging.getLogger("companion").info("goal set")
            logging.getLogger("companion").debug("not shown at INFO")
            h.flush()
        lines = path.read_text().splitlines()
        assert lines == ["<4>companion: failsafe state_stale at t=1.500", "<6>companion: goal set"]
    finally:
        root.handlers[:], root.level = saved


def test_terminal_format_keeps_its_timestamp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    path = tmp_path / "term.txt"
    other = tmp_path / "other.txt"
    try:
        with path.open("w") as f, other.open("w") as g:
            _journal_env(monkeypatch, g)             # JOURNAL_STREAM names another file: not ours
            h = setup_logging(logging.INFO, f)
            logging.getLogger("companion").warning("failsafe link_lost")
            h.flush()
        line = path.read_text().strip()
        assert not line.startswith("<") and " WARNING companion: failsafe link_lost" in line
        assert line[:4].isdigit()                    # asctime first
    finally:
        root.handlers[:], root.level = saved


def test_garbled_journal_stream_is_not_the_journal(monkeypatch: pytest.MonkeyPatch) -> None:
    for bad in ("", "12", "a:b", "1:2:3x"):
        monkeypatch.setenv("JOURNAL_STREAM", bad)
        assert not under_journal()


@pytest.fixture
def notify_sock(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    yield sock
    sock.close()


def test_status_reaches_systemd_as_one_line(notify_sock: socket.socket) -> None:
    n = Notifier()
    n.status("waiting for\nautopilot  1/1")
    assert notify_sock.recv(200) == b"STATUS=waiting for autopilot 1/1"
    n.close()


def test_waiting_for_autopilot_is_said_every_few_seconds_then_once_when_heard(
        notify_sock: socket.socket, caplog: pytest.LogCaptureFixture) -> None:
    now = [100.0]
    n = Notifier()
    w = AutopilotWait(1, 1, "udpin:127.0.0.1:14540", n, every_s=5.0, clock=lambda: now[0])
    caplog.set_level(logging.INFO, "companion")
    said = []
    for t in (100.0, 101.0, 104.9, 105.0, 107.0, 110.1):
        now[0] = t
        w.poll(False)
        said.append(len(caplog.records))
    assert said == [1, 1, 1, 2, 2, 3]
    assert caplog.records[0].getMessage() == "waiting for autopilot 1/1 on udpin:127.0.0.1:14540"
    for _ in range(3):
        assert notify_sock.recv(200) == b"STATUS=waiting for autopilot 1/1 on udpin:127.0.0.1:14540"
    w.poll(True, "px4")
    w.poll(True, "px4")
    assert len(caplog.records) == 4 and caplog.records[3].getMessage() == "autopilot 1/1 on udpin:127.0.0.1:14540 (px4)"
    assert notify_sock.recv(200) == b"STATUS=autopilot 1/1 on udpin:127.0.0.1:14540 (px4)"
    now[0] = 111.0
    w.poll(False)                                    # lost again: said at once, not after 5 s
    assert caplog.records[-1].getMessage().startswith("waiting for autopilot")
    n.close()
    with pytest.raises(ValueError, match="every_s=0"):
        AutopilotWait(1, 1, "x", n, every_s=0)
