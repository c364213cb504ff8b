"""Asking the autopilot for the service's streams and parameters, and reporting dropped input.

What to ask for is the dialect's table (`Dialect.streams`: ArduPilot gets no OBSTACLE_DISTANCE request,
which it cannot stream). SET_MESSAGE_INTERVAL requests go out one at a time, each waiting for its
COMMAND_ACK (an ACK names the command, not the message), so a refusal (DENIED, UNSUPPORTED, FAILED) is
pinned on its message, which is never asked for again. Requests go out in the first three rounds after
the autopilot is heard, for the streams not yet accepted (a request or its ACK can be lost), and all
again whenever state or range data has been missing for 2 s (an autopilot reboot forgets them). The
dialect's parameters (ArduCopter's GUID_OPTIONS and climb limits) are read
with PARAM_REQUEST_READ until answered, at most three times each.

Each round also reports the input dropped since the last one: malformed or non-finite messages as a
WARNING; frames from other sources on the link, which are normal behind mavlink-router, once at INFO
and afterwards at DEBUG.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.mavlink.dialect import RATE_SCAN, RATE_STATE, Dialect
from companion.mavlink.link import Link

log = logging.getLogger("companion")
ROUND_S = 5.0                # between rounds
ACK_WAIT_S = 0.5             # an autopilot answers a command within this (PX4, ArduPilot: milliseconds)
PARAM_TRIES = 3
EAGER_ROUNDS = 3             # rounds that ask whatever the data says
DATA_GONE_S = 2.0            # state or range data missing this long: ask again
REFUSED = frozenset({M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_FAILED})


async def _pause(stop: asyncio.Event, seconds: float) -> None:
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), seconds)


class StreamView(Protocol):
    """What the request rounds read of the service's view of the vehicle (companion.service.fusion)."""

    @property
    def dialect(self) -> Dialect | None: ...
    @property
    def state_t(self) -> float: ...
    @property
    def range_t(self) -> float: ...
    @property
    def params(self) -> dict[str, float]: ...
    @property
    def acks(self) -> dict[int, int]: ...
    @property
    def ack_count(self) -> Counter[int]: ...
    @property
    def dropped(self) -> Counter[str]: ...
    @property
    def ignored_source(self) -> int: ...
    @property
    def foreign_sources(self) -> set[tuple[int, int]]: ...


class StreamSettings(Protocol):
    """What the request rounds read of the [mavlink] config: whom to ask, and the configured rates."""

    @property
    def autopilot_system(self) -> int: ...
    @property
    def autopilot_component(self) -> int: ...
    @property
    def state_hz(self) -> float: ...
    @property
    def scan_hz(self) -> float: ...


@dataclass
class StreamRequests:
    """The request rounds of one service run: what was refused, which parameters were asked for, and what
    was reported dropped so far."""

    view: StreamView
    link: Link
    cfg: StreamSettings
    clock: Callable[[], float]
    refused: set[int] = field(default_factory=set)
    accepted: set[int] = field(default_factory=set)     # intervals in force: the eager rounds skip them
    param_tries: Counter[str] = field(default_factory=Counter)
    rounds: int = 0
    _queue: list[tuple[int, float]] = field(default_factory=list)     # lockstep (step): this round's rest
    _waiting: tuple[int, float, int] | None = None   # lockstep: (message id, asked at, SET_MESSAGE_INTERVAL ACKs then)
    _next_round_t: float = -math.inf
    reported: Counter[str] = field(default_factory=Counter)
    foreign_reported: int = 0
    foreign_said: bool = False

    async def run(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            if self.view.dialect is None:     # nothing is asked before the autopilot is heard
                await _pause(stop, 0.1)
                continue
            await self.round(stop)
            self.report()
            await _pause(stop, ROUND_S)

    async def round(self, stop: asyncio.Event) -> None:
        """One round: the streams (when due) and the parameters not read yet."""
        for mid, hz in self._wanted():
            if stop.is_set():
                break
            self._settle(mid, await self._ask(stop, M.MAV_CMD_SET_MESSAGE_INTERVAL, float(mid), 1e6 / hz))
        self._read_params()

    def step(self, t: float) -> None:
        """Lockstep: the rounds on the vehicle's clock, run from the tick (the service's `run` task then only
        waits), so the requests go out at simulated times the flight alone decides; waiting for ACKs on the
        wall clock let them land wherever the machine's speed put them. One request at a time, as `round`
        asks: the next goes out with the tick after its ACK, or after ACK_WAIT_S of simulated time."""
        v = self.view
        if v.dialect is None:
            return
        cmd = M.MAV_CMD_SET_MESSAGE_INTERVAL
        if self._waiting is not None:
            mid, sent_t, before = self._waiting
            if v.ack_count[cmd] > before:
                self._settle(mid, v.acks.get(cmd))
            elif t - sent_t < ACK_WAIT_S:
                return
            else:
                self._settle(mid, None)
            self._waiting = None
        if not self._queue and t >= self._next_round_t:
            self._queue = self._wanted()
            self._read_params()
            self.report()
            self._next_round_t = t + ROUND_S
        if self._queue:
            mid, hz = self._queue.pop(0)
            self._waiting = (mid, t, v.ack_count[cmd])
            self._send(cmd, float(mid), 1e6 / hz)

    def _wanted(self) -> list[tuple[int, float]]:
        """This round's stream requests, (message id, Hz): every stream not accepted nor refused, in the
        eager rounds and whenever the data has gone; none otherwise."""
        v, m = self.view, self.cfg
        d = v.dialect
        if d is None:
            return []
        t = self.clock()
        gone = t - v.state_t > DATA_GONE_S or t - v.range_t > DATA_GONE_S
        if gone:                              # an autopilot reboot forgets every interval asked for
            self.accepted.clear()
        if not (self.rounds < EAGER_ROUNDS or gone):
            return []
        self.rounds += 1
        rates = {RATE_STATE: m.state_hz, RATE_SCAN: m.scan_hz}
        return [(mid, rates[rate] if isinstance(rate, str) else rate) for mid, rate in d.streams
                if mid not in self.refused and mid not in self.accepted]

    def _settle(self, mid: int, result: int | None) -> None:
        """What the ACK to a stream request said (None: none came): accepted, or refused for good."""
        if result == M.MAV_RESULT_ACCEPTED:
            self.accepted.add(mid)
        elif result in REFUSED:
            self.refused.add(mid)
            log.info("the autopilot refused to stream %s (MAV_RESULT %d): not asked again", _msg_name(mid), result)

    def _read_params(self) -> None:
        """PARAM_REQUEST_READ for each of the dialect's parameters not answered yet, at most PARAM_TRIES times."""
        v, m = self.view, self.cfg
        d = v.dialect
        if d is None:
            return
        for name in d.params:
            if name not in v.params and self.param_tries[name] < PARAM_TRIES:
                self.param_tries[name] += 1
                self.link.send(self.link.mav.param_request_read_encode(m.autopilot_system, m.autopilot_component,
                                                                       name.encode(), -1))
                if self.param_tries[name] == PARAM_TRIES:
                    log.info("asked for %s %d times; until it answers the dialect's default applies", name,
                             PARAM_TRIES)

    def _send(self, cmd: int, *params: float) -> None:
        m = self.cfg
        p = list(params) + [0.0] * (7 - len(params))
        self.link.send(self.link.mav.command_long_encode(m.autopilot_system, m.autopilot_component, cmd, 0, *p))

    async def _ask(self, stop: asyncio.Event, cmd: int, *params: float) -> int | None:
        """Send a COMMAND_LONG and wait for its ACK: the result, or None when none came in time."""
        v = self.view
        before = v.ack_count[cmd]
        self._send(cmd, *params)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + ACK_WAIT_S
        while v.ack_count[cmd] == before and loop.time() < deadline and not stop.is_set():
            await asyncio.sleep(0.01)
        return v.acks.get(cmd) if v.ack_count[cmd] > before else None

    def report(self) -> None:
        """Log what was dropped since the last report (see the module docstring for the levels)."""
        v = self.view
        new = {k: n - self.reported[k] for k, n in v.dropped.items() if n > self.reported[k]}
        if new:
            log.warning("dropped input since the last report: %s", new)
            self.reported = Counter(v.dropped)
        foreign = v.ignored_source - self.foreign_reported
        if foreign > 0:
            if not self.foreign_said:
                log.info("ignoring frames from other sources on the link (%d so far, from %s): normal when other "
                         "components share it", foreign, sorted(v.foreign_sources))
                self.foreign_said = True
            else:
                log.debug("ignored %d frames from other sources since the last report", foreign)
            self.foreign_reported = v.ignored_source


def _msg_name(mid: int) -> str:
    cls = M.mavlink_map.get(mid)
    return str(cls.msgname) if cls is not None else str(mid)
