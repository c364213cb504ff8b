"""The service's MAVLink link: one URL, pymavlink kept off the event loop, one autopilot only.

UDP is read on the event loop itself (a non-blocking socket and `add_reader`); serial and TCP, whose reads
and writes can block, have a reader and a writer thread that hand messages to the loop, so neither a slow
port nor a full socket ever blocks the tick.

UDP is our own socket under pymavlink's parser, not pymavlink's udpin mode: that mode answers every
address that ever sent a datagram, for good, and binds with SO_REUSEADDR so a second instance shares
the port silently. Here the socket binds exclusively (a port in use is an address.PortInUseError naming it)
and the link talks to one peer: the configured address, or the sender of the first valid HEARTBEAT
of a flight controller (from the configured autopilot system/component: `from_config`), pinned from then
on. Datagrams from anyone else are counted and dropped unparsed, but for the configured sensor sources'
range messages: each source's address is learned from its first range message and kept the same way
(`sensor_at`), so another sender claiming that source is dropped, and once every source is known a
stranger's datagram is not even parsed. Without signing nothing moves the pin but a restart of the service (an unsigned
HEARTBEAT proves nothing about who sent it); with signing on, another address takes over only once the
peer has been silent for `takeover_after_s`, and only with a verified signed HEARTBEAT. State stays
bounded whatever arrives.

Frames of message ids the dialect does not know get their header back from their bytes, or are bad frames
(companion.mavlink.frames). The UDP peer gate and the sink that batches a tick's frames are in
companion.mavlink.udp; the URL, address and exclusive-bind helpers in companion.mavlink.address.
`companion.mavlink.fake.FakeLink` feeds pymavlink-encoded bytes for tests, through the same decoding path,
with no sockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import queue
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core import signing
from companion.mavlink.address import Address, bind_udp, parse_address, parse_url
from companion.mavlink.frames import known_source
from companion.mavlink.udp import PeerGate, UdpSink

MAX_DATAGRAM = 65535
DRAIN_DATAGRAMS = 64           # per readable event: a flood cannot starve the loop's other callbacks


class LinkSettings(Protocol):
    """What `MavlinkLink.from_config` reads of a [mavlink] config (companion.config.MavlinkConfig)."""

    @property
    def url(self) -> str: ...
    @property
    def system_id(self) -> int: ...
    @property
    def component_id(self) -> int: ...
    @property
    def autopilot_system(self) -> int: ...
    @property
    def autopilot_component(self) -> int: ...
    @property
    def signing_key_file(self) -> str: ...
    @property
    def autopilot_address(self) -> str: ...

    def range_sources(self) -> frozenset[tuple[int, int]]: ...


class Link(Protocol):
    mav: Any

    def start(self, deliver: Callable[[Any], None]) -> None: ...

    def send(self, msg: Any) -> None: ...

    def batch(self) -> AbstractContextManager[None]: ...

    def close(self) -> None: ...


RANGE_TYPES = frozenset({"DISTANCE_SENSOR", "OBSTACLE_DISTANCE", "OBSTACLE_DISTANCE_3D"})


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """What the link dropped and why (a snapshot; `signing` is all zero without a key)."""

    strangers: int
    takeovers: int
    unsent: int                   # frames with no peer yet to go to
    bad_frames: int               # garbage, wrong CRC, refused signature
    peer: Address | None
    signing: signing.SigningCounts


@dataclass
class MavlinkLink:
    """A real link. Construct, then `start(deliver)`; `deliver` runs on the event loop."""

    url: str
    system_id: int
    component_id: int
    autopilot_system: int | None = None    # None: any system (from_config sets the configured one)
    autopilot_component: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)     # never printed
    autopilot_address: str = ""            # UDP: pin the peer to HOST:PORT instead of learning it
    takeover_after_s: float = 1.5          # UDP: a silent peer may be replaced after this long
    link_id: int = 0                       # the signing stream's link id
    # UDP: range messages from these (system, component) pairs are read from any address (a depth camera's
    # or lidar's driver beside the service sends from its own socket); nothing is ever sent to those
    sensor_sources: frozenset[tuple[int, int]] = frozenset()
    sensor_frames: int = field(init=False, default=0)
    # UDP: each sensor source's address, learned from its first range message (as the autopilot's is) and
    # kept: range messages claiming that source from any other address are dropped, and once every source is
    # known a stranger's datagram is dropped unparsed
    sensor_at: dict[tuple[int, int], Address] = field(init=False, default_factory=dict)
    conn: Any = field(init=False, default=None)
    mav: Any = field(init=False)
    gate: PeerGate | None = field(init=False, default=None)
    bad_frames: int = field(init=False, default=0)
    _rx: Any = field(init=False, default=None)
    _sock: socket.socket | None = field(init=False, default=None)
    _sink: UdpSink | None = field(init=False, default=None)
    _out: queue.Queue[Any] = field(default_factory=queue.Queue)
    _stop: threading.Event = field(default_factory=threading.Event)
    _threads: list[threading.Thread] = field(default_factory=list)
    _loop: asyncio.AbstractEventLoop | None = field(init=False, default=None)

    @classmethod
    def from_config(cls, m: LinkSettings, link_timeout_s: float = 1.5,
                    sensor_sources: frozenset[tuple[int, int]] | None = None) -> MavlinkLink:
        """The link the service's [mavlink] config asks for (key loaded, peer pinned as configured); its sensor
        sources are m.range_sources() unless given."""
        key = signing.load_key(m.signing_key_file, "mavlink.signing_key_file") if m.signing_key_file else None
        return cls(m.url, m.system_id, m.component_id, m.autopilot_system, m.autopilot_component, key,
                   m.autopilot_address, link_timeout_s,
                   sensor_sources=m.range_sources() if sensor_sources is None else sensor_sources)

    def __post_init__(self) -> None:
        device, baud = parse_url(self.url)
        if self.autopilot_address and not self.url.startswith(("udpin:", "udp:")):
            raise ValueError(f"mavlink.autopilot_address={self.autopilot_address!r} is for udpin: URLs only "
                             f"(mavlink.url={self.url!r} has one peer already)")
        kind, _, rest = self.url.partition(":")
        if kind in ("udpin", "udp", "udpout"):
            self._open_udp(kind, rest)
            return
        kw: dict[str, Any] = {"source_system": self.system_id, "source_component": self.component_id,
                              "dialect": "ardupilotmega", "autoreconnect": True}
        if baud is not None:
            kw["baud"] = baud
        # pymavlink picks its MAVLink 1 dialect unless MAVLINK20 is set when the connection is made; the
        # spec (and PX4's offboard API) wants MAVLink 2 on the wire
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil  # serial and TCP only: UDP, the SITL and companion case, never loads it

        self.conn = mavutil.mavlink_connection(device, **kw)
        self.conn.mav = signing.new_mav(self.conn, self.system_id, self.component_id, self.signing_key,
                                        self.link_id)
        self.mav = self._rx = self.conn.mav

    def _open_udp(self, kind: str, host_port: str) -> None:
        host, port = parse_address(host_port, "mavlink.url")
        fixed = parse_address(self.autopilot_address, "mavlink.autopilot_address") if self.autopilot_address \
            else None
        if kind == "udpout":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((host, port))           # a connected socket hears only its peer
            fixed = (host, port)
        else:
            sock = bind_udp(host, port, f"mavlink.url={self.url}")
        self._sock = sock
        self.gate = PeerGate(self.takeover_after_s, fixed, signed=self.signing_key is not None)
        self._sink = UdpSink(sock, self.gate)
        table = signing.StreamTable()             # one timestamp table for what is sent and what is heard
        self.mav = signing.new_mav(self._sink, self.system_id, self.component_id, self.signing_key, self.link_id,
                                   table)
        self._rx = signing.new_mav(None, self.system_id, self.component_id, self.signing_key, self.link_id, table)

    def counters(self) -> LinkCounters:
        g, s = self.gate, self._sink
        return LinkCounters(g.strangers if g else 0, g.takeovers if g else 0, s.unsent if s else 0,
                            self.bad_frames, g.peer if g else None, signing.counts(self._rx))

    def _parse(self, data: bytes) -> list[Any]:
        """The valid messages in one datagram (a datagram holds whole frames: nothing carries over)."""
        rx = self._rx
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:   # pymavlink raises on some corrupt frames even when robust
            msgs = [None]
        finally:            # a cut frame's bytes never wait for the next datagram (nor hold memory)
            rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, M.HEADER_LEN_V1 + 2
            rx.have_prefix_error = False
        good = [m for m in (known_source(rx, m) for m in msgs) if m is not None]
        self.bad_frames += len(msgs) - len(good)
        return good

    def _is_autopilot_heartbeat(self, msg: Any) -> bool:
        """A flight controller's HEARTBEAT (a ground station's says MAV_AUTOPILOT_INVALID), from the
        configured system and component when they are set."""
        return bool(msg.get_type() == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID
                    and self.autopilot_system in (None, msg.get_srcSystem())
                    and self.autopilot_component in (None, msg.get_srcComponent()))

    def accept_datagram(self, data: bytes, addr: Address, now_s: float) -> list[Any]:
        """What one UDP datagram delivers: the peer's messages; a stranger's only when it takes over."""
        gate = self.gate
        assert gate is not None
        if gate.is_peer(addr):
            msgs = self._parse(data)
            if msgs:
                gate.heard(now_s)
            return msgs
        takeover = gate.may_take_over(now_s)
        sensors = self.sensor_at
        learning = len(sensors) < len(self.sensor_sources)
        if not (takeover or learning or addr in sensors.values()):
            gate.strangers += 1
            return []
        msgs = self._parse(data)
        if takeover and any(self._is_autopilot_heartbeat(m) for m in msgs):
            gate.adopt(addr, now_s)
            return msgs
        sensed = [m for m in msgs if m.get_type() in RANGE_TYPES and self._sensor_from(m, addr)]
        if sensed:                               # a companion-side sensor: its range messages only
            self.sensor_frames += len(sensed)
            return sensed
        gate.strangers += 1
        return []

    def _sensor_from(self, msg: Any, addr: Address) -> bool:
        """A range message from a configured sensor source at that source's address (learned here if new)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src not in self.sensor_sources:
            return False
        return self.sensor_at.setdefault(src, addr) == addr

    def start(self, deliver: Callable[[Any], None]) -> None:
        """Deliver every message on the running event loop. UDP is read on the loop itself (a non-blocking
        socket and `add_reader`): no thread hand-off per datagram, which in lockstep SITL cost a wake-up and a
        GIL switch for each of ~150 datagrams a simulated second. Serial and TCP, whose reads can block, keep
        a reader and a writer thread."""
        loop = asyncio.get_running_loop()
        if self._sock is not None:
            self._sock.setblocking(False)
            self._loop = loop
            loop.add_reader(self._sock.fileno(), self._drain_udp, deliver)
            return

        def hand(msg: Any) -> None:
            loop.call_soon_threadsafe(deliver, msg)

        for fn in (self._read_conn, self._write_conn):
            t = threading.Thread(target=fn, args=(hand,), daemon=True, name=f"mavlink-{fn.__name__.strip('_')}")
            t.start()
            self._threads.append(t)

    def _drain_udp(self, deliver: Callable[[Any], None]) -> None:
        """What the socket holds, up to DRAIN_DATAGRAMS datagrams (then the loop runs its other callbacks)."""
        sock = self._sock
        assert sock is not None
        for _ in range(DRAIN_DATAGRAMS):
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:                      # an ICMP error surfaced (peer gone): UDP, so keep reading
                continue
            for msg in self.accept_datagram(data, (addr[0], addr[1]), time.monotonic()):
                deliver(msg)

    def _read_conn(self, hand: Callable[[Any], None]) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception:  # a broken frame or a device hiccup: keep reading
                continue
            if msg is None:
                continue
            known = known_source(self._rx, msg)
            if known is None:
                self.bad_frames += 1
            else:
                hand(known)

    def _write_conn(self, hand: Callable[[Any], None]) -> None:
        while not self._stop.is_set():
            try:
                msg = self._out.get(timeout=0.2)
            except queue.Empty:
                continue
            # the port vanished: the next send retries
            with contextlib.suppress(OSError):
                self.conn.mav.send(msg)

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Within it, UDP frames wait and leave together at its end (UdpSink); serial and TCP are unchanged."""
        sink = self._sink if self._sock is not None else None
        if sink is None or sink.held is not None:
            yield
            return
        sink.held = []
        try:
            yield
        finally:
            sink.release()

    def send(self, msg: Any) -> None:
        """UDP goes straight out from the caller (a non-blocking datagram send, dropped if the socket is
        full); serial and TCP writes, which can block, go through the writer thread."""
        if self._sock is not None:
            self.mav.send(msg)
            return
        self._out.put(msg)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        if self._sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
        if self.conn is not None:
            self.conn.close()
