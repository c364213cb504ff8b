"""One MAVLink instance of the bridge: a UDP socket bound on its own loopback port, sending to a
client's well-known port (14540 offboard API, 14550 ground station), answering whoever writes to it."""

from __future__ import annotations

import math
import socket
import zlib
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core import signing
from companion.core.fields import REQUIRED, Checked, also, checked, one_of
from companion.core.mavfast import datagrams

MAX_DATAGRAM = 65535
MAX_PAYLOAD = 1400    # frames sent together stay within one Ethernet MTU, as PX4 packs its UDP datagrams


def _is_port(v: object) -> bool:
    return isinstance(v, int) and 1 <= v <= 65535


@dataclass(frozen=True, slots=True)
class LinkConfig(Checked):
    WHERE = "links.{name}"

    name: str
    local_port: int = checked(REQUIRED, _is_port, "must be a port number 1-65535")
    remote_port: int = checked(REQUIRED, _is_port, "must be a port number 1-65535")
    host: str = checked("127.0.0.1", bool, "must not be empty")
    lockstep_client: bool = False     # this client's messages pace lockstep
    # stream rates: onboard (state at 50 Hz) or gcs (PX4 normal mode)
    profile: str = one_of("onboard", ("onboard", "gcs"))
    # MAVLink 2 signing key (32 bytes, raw or hex): sign all, refuse unsigned
    signing_key_file: str = also(checked("", lambda p: isinstance(p, str), "must be a path"),
                                 parse=lambda p, name: signing.load_key(p, name, warn=False) if p else None)


class _Sink:
    """pymavlink writes encoded frames to `file.write`; this sends them to the link's peer."""

    def __init__(self, link: Link) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link.pending.append(buf)


@dataclass
class Link:
    cfg: LinkConfig
    sysid: int = 1
    compid: int = 1
    sock: socket.socket = field(init=False)
    mav: Any = field(init=False)
    peer: tuple[str, int] = field(init=False)
    intervals_s: dict[int, float] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)
    sensor_due_s: dict[int, float] = field(default_factory=dict)      # sensor messages go out with the scans
    earliest_s: float = 0.0
    pending: list[bytes] = field(default_factory=list)                # frames encoded since the last flush
    flush_due_s: float = 0.0                                          # a ground station's next stream flush
    received: int = 0
    bad: int = 0
    send_errors: int = 0

    def __post_init__(self) -> None:
        self.cfg.validate()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.cfg.host, self.cfg.local_port))
        self.sock.setblocking(False)
        self.peer = (self.cfg.host, self.cfg.remote_port)
        key = signing.load_key(self.cfg.signing_key_file, f"links.{self.cfg.name}.signing_key_file") \
            if self.cfg.signing_key_file else None
        # each link its own signing stream id, so a client hearing two links sees two streams
        self.mav = signing.new_mav(_Sink(self), self.sysid, self.compid, key, zlib.crc32(self.cfg.name.encode()))

    def share_signing(self, table: signing.StreamTable) -> None:
        """Keep this link's signing timestamps in `table`, the bridge's one for every link of this system (a
        frame heard or sent on one link is then not new on another); nothing when the link signs nothing."""
        if self.mav.signing.secret_key is not None:
            self.mav.table = table
            self.mav.signing.stream_timestamps = table.streams

    def flush(self) -> None:
        """Send the frames encoded since the last flush, several to a datagram (up to MAX_PAYLOAD bytes).

        One datagram per step and link instead of one per message: each sendto costs about 10 us.
        """
        if not self.pending:
            return
        frames, self.pending = self.pending, []
        for d in datagrams(frames, MAX_PAYLOAD):
            self.send_bytes(d)

    def send_bytes(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            self.send_errors += 1      # nobody listening yet: UDP, so keep going

    def receive(self) -> list[Any]:
        """Every message waiting on the socket, decoded; garbage is counted and dropped."""
        out: list[Any] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            self._reset_parser()                     # a datagram holds whole frames: garbage never spills over
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some corrupt frames even when robust
                self.bad += 1
                continue
            good = 0
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad += 1
                else:
                    self.received += 1
                    good += 1
                    out.append(m)
            if good:                                 # answer the client where it writes from; a stray datagram
                self.peer = (addr[0], addr[1])       # (no valid frame) never takes the telemetry over

    def set_interval(self, msg_id: int, interval_s: float, t_s: float) -> None:
        """Stream msg_id every interval_s of simulated time (0 stops it).

        Asking for the interval already in force changes nothing, and a new interval keeps to the grid
        of its multiples, so when a request arrives never shifts the stream's phase (lockstep repeats).
        """
        if abs(self.intervals_s.get(msg_id, -1.0) - interval_s) < 1e-9:
            return
        self.intervals_s[msg_id] = interval_s
        if interval_s > 0:
            self.next_due_s[msg_id] = math.ceil(t_s / interval_s - 1e-9) * interval_s
            self.earliest_s = min(self.earliest_s, self.next_due_s[msg_id])

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def due_now(self, t_s: float) -> list[int]:
        """The periodic messages due at simulated time t_s; books each one's next slot."""
        if t_s + 1e-9 < self.earliest_s:
            return []
        out = []
        earliest = float("inf")
        for msg_id, interval in self.intervals_s.items():
            if interval <= 0.0:
                continue
            nxt = self.next_due_s.get(msg_id, 0.0)
            if t_s + 1e-9 >= nxt:
                out.append(msg_id)
                nxt = max(nxt + interval, t_s)
                self.next_due_s[msg_id] = nxt
            earliest = min(earliest, nxt)
        self.earliest_s = earliest
        return out

    def signing_counts(self) -> signing.SigningCounts:
        """Frames verified, and refused as badly signed or unsigned (all zero when signing is off)."""
        return signing.counts(self.mav)

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.flush()
        self.sock.close()
