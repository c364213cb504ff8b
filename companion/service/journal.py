"""The service's logging on a terminal or under systemd, and the operator's "waiting for autopilot" line.

Under systemd (JOURNAL_STREAM names our stderr) lines carry no timestamp of their own, since journald
stamps each, and start with a syslog priority `<N>`, so `journalctl -p warning` shows the failsafes.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

from companion.service.sdnotify import Notifier

log = logging.getLogger("companion")

# logging level (at least) -> syslog priority, most severe first (sd-daemon(3): <2> crit ... <7> debug)
PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6), (0, 7))
TERMINAL_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
JOURNAL_FORMAT = "%(name)s: %(message)s"


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (levels between the named ones take the lower one's)."""
    return next(p for lvl, p in PRIORITIES if levelno >= lvl)


class JournalFormatter(logging.Formatter):
    """`<N>name: message`; every line of a multi-line record (a traceback) carries the priority."""

    def __init__(self) -> None:
        super().__init__(JOURNAL_FORMAT)

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines())


def under_journal(stream: TextIO | None = None) -> bool:
    """True when JOURNAL_STREAM ("device:inode") is the stream's file (default stderr), as systemd sets it."""
    want = os.environ.get("JOURNAL_STREAM", "")
    dev, sep, ino = want.partition(":")
    if not (sep and dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (int(dev), int(ino))


def setup_logging(level: int = logging.INFO, stream: TextIO | None = None) -> logging.Handler:
    """One handler on the root logger: journald's format under systemd, timestamps on a terminal."""
    s = stream or sys.stderr
    handler = logging.StreamHandler(s)
    handler.setFormatter(JournalFormatter() if under_journal(s) else logging.Formatter(TERMINAL_FORMAT))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    return handler


@dataclass(slots=True)
class AutopilotWait:
    """Says every `every_s` that the service is still waiting for its autopilot, in the log and as the
    systemd STATUS, and once when the autopilot is heard; call `poll` from every tick."""

    system: int
    component: int
    url: str
    notifier: Notifier
    every_s: float = 5.0
    clock: Callable[[], float] = time.monotonic
    _said_s: float = field(default=-math.inf, init=False)
    _heard: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.every_s) and self.every_s > 0):
            raise ValueError(f"AutopilotWait every_s={self.every_s!r} must be > 0")

    def poll(self, heard: bool, dialect: str = "") -> None:
        """`heard`: the autopilot's HEARTBEAT has arrived (the service knows its dialect)."""
        who = f"autopilot {self.system}/{self.component} on {self.url}"
        if heard:
            if not self._heard:
                self._heard = True
                log.info("%s%s", who, f" ({dialect})" if dialect else "")
                self.notifier.status(f"{who}{f' ({dialect})' if dialect else ''}")
            return
        now = self.clock()
        if self._heard or now - self._said_s >= self.every_s:   # lost after being heard: say so at once
            self._heard = False
            self._said_s = now
            log.info("waiting for %s", who)
            self.notifier.status(f"waiting for {who}")
