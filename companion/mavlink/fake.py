"""A link for tests and tools: encoded bytes or message objects in, decoded as the real link does; what the
service sends is kept, encoded, in `sent` (no sockets, no threads)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M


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

    def batch(self) -> contextlib.AbstractContextManager[None]:
        """Sends are recorded as they happen (a tick's batching is the real link's business)."""
        return contextlib.nullcontext()

    def close(self) -> None:
        self._deliver = None

    def sent_of(self, mtype: str) -> list[Any]:
        return [m for m in self.sent if m.get_type() == mtype]
