"""systemd notifications (READY, WATCHDOG, STATUS) without a dependency: a datagram to $NOTIFY_SOCKET.

Outside systemd (no NOTIFY_SOCKET) every call is a no-op.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time


class Notifier:
    def __init__(self) -> None:
        addr = os.environ.get("NOTIFY_SOCKET", "")
        self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() else 0.0
        self._last = 0.0
        self._sock: socket.socket | None = None
        if self._addr:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    def notify(self, state: str) -> None:
        if self._sock is None:
            return
        with contextlib.suppress(OSError):     # systemd gone (shutdown): nothing to tell
            self._sock.sendto(state.encode(), self._addr)

    def ready(self) -> None:
        self.notify("READY=1")

    def status(self, text: str) -> None:
        """STATUS=: the one line `systemctl status` shows (what the service is doing, or waiting for)."""
        self.notify("STATUS=" + " ".join(text.split()))

    def watchdog(self) -> None:
        """Ping at most twice per watchdog period; call it from the tick loop."""
        if self.watchdog_s <= 0:
            return
        now = time.monotonic()
        if now - self._last >= self.watchdog_s / 2:
            self._last = now
            self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
