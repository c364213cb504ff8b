"""The service's MAVLink link: one URL, pymavlink kept off the event loop.

A reader thread blocks in pymavlink and hands each message to the event loop; a writer thread
sends, so neither a slow serial port nor a full socket ever blocks the tick. Only messages from the
configured autopilot system/component are passed on. `FakeLink` feeds pymavlink-encoded bytes for
tests, through the same decoding path, with no sockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M


class Link(Protocol):
    mav: Any

    def start(self, deliver: Callable[[Any], None]) -> None: ...

    def send(self, msg: Any) -> None: ...

    def close(self) -> None: ...


def parse_url(url: str) -> tuple[str, int | None]:
    """pymavlink device string and baud for a URL: udpin:HOST:PORT, udpout:, tcp:, /dev/ttyX:BAUD."""
    if url.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")):
        host_port = url.split(":", 1)[1]
        if ":" not in host_port or not host_port.rsplit(":", 1)[1].isdigit():
            raise ValueError(f"mavlink.url={url!r}: expected {url.split(':')[0]}:HOST:PORT")
        if not 1 <= int(host_port.rsplit(":", 1)[1]) <= 65535:
            raise ValueError(f"mavlink.url={url!r}: the port must be 1-65535")
        return url, None
    if url.startswith("/dev/") or url.startswith("COM"):
        dev, _, baud = url.partition(":")
        if not baud.isdigit():
            raise ValueError(f"mavlink.url={url!r}: a serial device needs a baud rate, e.g. /dev/ttyAMA0:921600")
        return dev, int(baud)
    raise ValueError(f"mavlink.url={url!r}: use udpin:, udpout:, tcp: or a serial device with :BAUD")


@dataclass
class MavlinkLink:
    """A real link. Construct, then `start(deliver)`; `deliver` runs on the event loop."""

    url: str
    system_id: int
    component_id: int
    conn: Any = field(init=False)
    mav: Any = field(init=False)
    _out: queue.Queue[Any] = field(default_factory=queue.Queue)
    _stop: threading.Event = field(default_factory=threading.Event)
    _threads: list[threading.Thread] = field(default_factory=list)
    _udp: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        device, baud = parse_url(self.url)
        kw: dict[str, Any] = {"source_system": self.system_id, "source_component": self.component_id,
                              "dialect": "ardupilotmega", "autoreconnect": True}
        if baud is not None:
            kw["baud"] = baud
        # pymavlink picks its MAVLink 1 dialect unless MAVLINK20 is set when the connection is made; the
        # spec (and PX4's offboard API) wants MAVLink 2 on the wire
        os.environ["MAVLINK20"] = "1"
        self.conn = mavutil.mavlink_connection(device, **kw)
        if not type(self.conn.mav).__module__.startswith("pymavlink.dialects.v20."):
            raise RuntimeError("pymavlink did not open a MAVLink 2 connection")
        self.conn.mav.robust_parsing = True
        self.mav = self.conn.mav
        self._udp = isinstance(self.conn, mavutil.mavudp)
        if self._udp:
            self.conn.port.setblocking(False)

    def start(self, deliver: Callable[[Any], None]) -> None:
        loop = asyncio.get_running_loop()

        def read() -> None:
            while not self._stop.is_set():
                try:
                    msg = self.conn.recv_match(blocking=True, timeout=0.2)
                except Exception:  # a broken frame or a device hiccup: keep reading
                    continue
                if msg is not None and msg.get_type() != "BAD_DATA":
                    loop.call_soon_threadsafe(deliver, msg)

        def write() -> None:
            while not self._stop.is_set():
                try:
                    msg = self._out.get(timeout=0.2)
                except queue.Empty:
                    continue
                # nobody listening yet (UDP) or the port vanished: the next send retries
                with contextlib.suppress(OSError):
                    self.conn.mav.send(msg)

        for fn in (read, write):
            t = threading.Thread(target=fn, daemon=True, name=f"mavlink-{fn.__name__}")
            t.start()
            self._threads.append(t)

    def send(self, msg: Any) -> None:
        """UDP goes straight out from the caller (a non-blocking datagram send, dropped if the socket is
        full); serial and TCP writes, which can block, go through the writer thread."""
        if self._udp:
            with contextlib.suppress(OSError):        # full buffer or nobody listening: UDP drops it
                self.conn.mav.send(msg)
            return
        self._out.put(msg)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self.conn.close()


class FakeLink:
    """A link for tests: `feed(bytes_or_msg)` decodes like the real one; sent messages land in `sent`."""

    def __init__(self, system_id: int = 1, component_id: int = 196) -> None:
        self.mav = M.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._peer = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sent: list[Any] = []
        self._deliver: Callable[[Any], None] | None = None

    def start(self, deliver: Callable[[Any], None]) -> None:
        self._deliver = deliver

    def feed(self, data: bytes | Any, src_system: int = 1, src_component: int = 1) -> None:
        """Deliver encoded bytes, or a message object encoded as from (src_system, src_component)."""
        if not isinstance(data, bytes | bytearray):
            self._peer.srcSystem, self._peer.srcComponent = src_system, src_component
            data = data.pack(self._peer)
        assert self._deliver is not None, "start() first"
        for msg in self.mav.parse_buffer(bytes(data)) or []:
            if msg.get_type() != "BAD_DATA":
                self._deliver(msg)

    def send(self, msg: Any) -> None:
        msg.pack(self.mav)
        self.sent.append(msg)

    def close(self) -> None:
        self._deliver = None

    def sent_of(self, mtype: str) -> list[Any]:
        return [m for m in self.sent if m.get_type() == mtype]
