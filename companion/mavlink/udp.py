"""A UDP link's one peer and what it sends there: `PeerGate`, which address the link talks to and when
another may take over, and `UdpSink`, where pymavlink writes each frame for that peer (a tick's frames
batched into few datagrams)."""

from __future__ import annotations

import contextlib
import math
import socket
from dataclasses import dataclass

from companion.core.mavfast import datagrams
from companion.mavlink.address import Address

MAX_BATCH = 1400          # a batch of frames stays within one Ethernet MTU


@dataclass
class PeerGate:
    """Which one address a UDP link talks to (pure bookkeeping, bounded: one peer and counters)."""

    takeover_after_s: float
    fixed: Address | None = None
    signed: bool = False          # signing on: a verified HEARTBEAT may move the peer after a silence
    peer: Address | None = None
    last_heard_s: float = -math.inf
    strangers: int = 0            # datagrams from other addresses, dropped
    takeovers: int = 0            # times a new address became the peer (the first included)

    def __post_init__(self) -> None:
        if self.fixed is not None:
            self.peer = self.fixed

    def is_peer(self, addr: Address) -> bool:
        return addr == self.peer

    def may_take_over(self, now_s: float) -> bool:
        """True before the first contact; after it only with signing on (a verified HEARTBEAT is asked for)
        and once the peer has been silent for takeover_after_s. A configured address never moves."""
        if self.fixed is not None:
            return False
        return self.peer is None or (self.signed and now_s - self.last_heard_s > self.takeover_after_s)

    def heard(self, now_s: float) -> None:
        self.last_heard_s = now_s

    def adopt(self, addr: Address, now_s: float) -> None:
        if addr != self.peer:
            self.takeovers += 1
        self.peer, self.last_heard_s = addr, now_s


class UdpSink:
    """pymavlink writes each encoded frame here; it goes to the peer, or nowhere before there is one.

    While `held` (a tick, MavlinkLink.batch) the frames wait and then leave together, several to a datagram
    (at most MAX_BATCH bytes, as PX4 packs its own): one send instead of one per message, and the
    autopilot reads a tick's commands and setpoint at once (lockstep SITL relies on that before the first
    stamped setpoint: a bridge that read them apart could step between them)."""

    def __init__(self, sock: socket.socket, gate: PeerGate) -> None:
        self.sock, self.gate = sock, gate
        self.unsent = 0
        self.held: list[bytes] | None = None

    def write(self, buf: bytes) -> None:
        if self.held is not None:
            self.held.append(bytes(buf))
            return
        self._send(buf)

    def _send(self, buf: bytes) -> None:
        peer = self.gate.peer
        if peer is None:
            self.unsent += 1
            return
        with contextlib.suppress(OSError):        # full buffer or nobody listening: UDP drops it
            self.sock.sendto(buf, peer)

    def release(self) -> None:
        frames, self.held = self.held or [], None
        for d in datagrams(frames, MAX_BATCH):
            self._send(d)

