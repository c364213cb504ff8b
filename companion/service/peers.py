"""The other vehicles of a fleet as the service hears them: each one's last shared state, and the obstacles it
makes for this tick (companion.planning.reciprocal: broadcast intent, each taking its half).

A peer's message (`companion/<vehicle>/state` on Zenoh, companion.core.wire.PeerState) is stamped with this
service's own clock when it arrives: two vehicles' clocks need not agree. Positions travel in the fleet's
shared frame: each vehicle's local frame lies at its `origin_m` in it ([fleet] origin_m). A peer silent for longer than
`peer_timeout_s` drops out of sharing; the scan still sees it, as any obstacle. While a peer is fresh, a
sensed obstacle within its hull (+ margin + match_m) is that peer seen by the rangefinder: it is left out,
so the peer counts once, at its broadcast velocity rather than one estimated from scans; the rangefinders'
returns off a fresh peer are dropped before tracking too (`mask_at`: the peers where they were when the
returns arrived), or the tracker's memory of them would linger behind the peer as a ghost that moves on the
scans' estimate. The cruise takes this vehicle's share of each conflict the planner left it in (`planes`,
reciprocal.take_share).

In lockstep (SITL) the messages do not go into the table as they arrive: Zenoh delivers them on the wall
clock, so which of a peer's messages a tick saw would change from run to run. They wait in a `PeerInbox`
instead and are taken by stamp: everything from before a state is handled (its scan's frames and its
tick) is what the peers sent at or before the last tick answered, each peer's message from that tick
waited for. Every service of one bridge ticks on the same steps and shares at the end of each tick (a
hold where it planned nothing), so a tick at t sees each peer's state of the tick before t, whoever runs
ahead. A SITL fleet flies the same every run (companion.eval.fleet_sitl). The wait blocks the event loop's
thread, as the tick itself does: in lockstep nothing else is due meanwhile (the bridge waits for this
tick's answer), and a peer that stops is waited for once (PEER_WAIT_S), or not at all once its Zenoh
session has closed (`PeerInbox.gone`). The inbox's bound (8 x MAX_PEERS messages) only matters to a flood:
a fleet's peers are never more than a tick ahead.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from companion.core.state import FloatArray, Obstacles
from companion.core.wire import PeerState
from companion.planning.reciprocal import PeerStates, ReciprocalConfig, carried, shared_obstacles, steer_for
from companion.service.inbox import STAMP_SLACK_S, PeerMask

log = logging.getLogger("companion")
Steer = Callable[[FloatArray], FloatArray]     # Cruise.command's steer
MAX_PEERS = 64          # bounded whatever arrives: the longest silent goes first
# lockstep: how long (wall time) a tick waits for its peers' states of the tick before. A peer's state is due
# within a tick's work; the bound only matters once a peer stops (waited for once, then not until it is back),
# and is ample so that a loaded machine (ten processes on two cores) never runs out of it mid-flight
PEER_WAIT_S = 5.0
STALL_WARNING = "lockstep: no state from peer(s)"    # logged when a wait runs out (fleet_sitl looks for it)
RESTART_S = 1.0         # lockstep: a clock going back this far is a new bridge (service.BRIDGE_RESTART_MS is it)


class PeerInbox:
    """Peers' messages from Zenoh's threads, handed to the tick's thread by stamp (lockstep).

    `take(upto_s)` returns, in arrival order, every message stamped at or before upto_s, first waiting (at
    most `wait_s` of wall time) until every expected peer has sent one stamped upto_s or later: a peer's
    messages come from one session, in order, so by then its earlier ones are in. Expected are the peers
    named up front ([fleet] peers) and every peer heard, until its session closes (`gone`). A peer that does
    not send in time (it hangs, or ticks on other steps) is not waited for again until it sends again.
    Bounded: at most `keep` messages wait (the oldest go first)."""

    def __init__(self, expected: Iterable[str] = (), wait_s: float = PEER_WAIT_S, keep: int = 8 * MAX_PEERS) -> None:
        self.wait_s = wait_s
        self._cond = threading.Condition()
        self._queue: deque[tuple[str, PeerState]] = deque(maxlen=keep)
        self.newest: dict[str, float] = dict.fromkeys(expected, -math.inf)   # each peer's newest stamp
        self._stalled: set[str] = set()
        self._gone: set[str] = set()      # peers whose session closed: not expected until their token is back
        self._upto_s = -math.inf          # the last take's: a stamp more than RESTART_S past it is an old run's
        self.waits = 0                    # takes that waited for a peer (Zenoh behind the MAVLink stream)
        self.late = 0                     # takes whose wait ran out (the peers then left behind are in `stalled`)
        self.waiting = False              # a take waits now (tests: put from another thread while it does)

    @property
    def stalled(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._stalled)

    def put(self, name: str, state: PeerState) -> None:
        with self._cond:
            if state.t_s > self._upto_s + RESTART_S > -math.inf:     # from a bridge's earlier run, still in flight
                return
            self._queue.append((name, state))
            if name not in self._gone:
                if name not in self.newest and len(self.newest) >= MAX_PEERS:   # bounded: the longest silent goes
                    del self.newest[min(self.newest, key=lambda k: self.newest[k])]
                self.newest[name] = max(self.newest.get(name, -math.inf), state.t_s)
                self._stalled.discard(name)
            self._cond.notify_all()

    def gone(self, name: str) -> None:
        """The peer's Zenoh session closed (its liveliness token went): it is not waited for, from now on and
        by a take waiting now (a fleet's services stop together; none should sit out PEER_WAIT_S for one that
        has already stopped); a message that was still on its way does not make it expected again."""
        with self._cond:
            self._gone.add(name)
            self.newest.pop(name, None)
            self._stalled.discard(name)
            self._cond.notify_all()

    def back(self, name: str) -> None:
        """The peer's session is up again (its token is back): its next message makes it expected."""
        with self._cond:
            self._gone.discard(name)

    def _behind(self, upto_s: float) -> list[str]:
        return [n for n, t in self.newest.items() if t < upto_s - STAMP_SLACK_S and n not in self._stalled]

    def take(self, upto_s: float) -> list[tuple[str, PeerState]]:
        with self._cond:
            self._upto_s = upto_s
            if self._behind(upto_s):
                self.waits += 1
                self.waiting = True
                try:
                    if not self._cond.wait_for(lambda: not self._behind(upto_s), self.wait_s):
                        self.late += 1
                        self._stalled.update(self._behind(upto_s))
                finally:
                    self.waiting = False
            out = [m for m in self._queue if m[1].t_s <= upto_s + STAMP_SLACK_S]
            if out:
                self._queue = deque((m for m in self._queue if m[1].t_s > upto_s + STAMP_SLACK_S),
                                    maxlen=self._queue.maxlen)
            return out

    def restart(self, t_s: float) -> None:
        """A new bridge, its run at t_s: what waits is from the old run, no stamp is owed, and a message stamped
        more than RESTART_S past t_s that still arrives is the old run's."""
        with self._cond:
            self._queue = deque((m for m in self._queue if m[1].t_s <= t_s + RESTART_S), maxlen=self._queue.maxlen)
            for n in self.newest:
                self.newest[n] = -math.inf
            self._stalled.clear()
            self._upto_s = t_s


@dataclass(frozen=True, slots=True)
class Heard:
    """A peer's last message and when it arrived (this service's clock, s)."""

    t_s: float
    state: PeerState


class PeerTable:
    """name -> the last message heard, for every vehicle but this one."""

    def __init__(self, own_name: str, cfg: ReciprocalConfig, match_m: float,
                 origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.own = own_name
        self.origin = np.array(origin_m, dtype=np.float64)
        self.cfg = cfg.validate("fleet")
        self.match_m = float(match_m)
        self.heard: dict[str, Heard] = {}
        self.inbox: PeerInbox | None = None     # lockstep: messages wait here (module docstring), taken by sync()
        self.upto_s = -math.inf                 # lockstep: the last tick answered: sync() takes what came before

    def answered(self, t_s: float) -> None:
        """Lockstep: the tick at t_s is done; from now on its peers' messages count."""
        self.upto_s = t_s

    def restart(self, t_s: float) -> None:
        """Lockstep: a new bridge, its first state at t_s: the table starts afresh, and the tick at t_s takes
        nothing (as the first tick after start-up)."""
        self.heard.clear()
        self.upto_s = -math.inf
        if self.inbox is not None:
            self.inbox.restart(t_s)

    def sync(self) -> None:
        """Lockstep: hear every message stamped at or before the last tick answered (waiting for each peer's
        from that tick), each as of its own stamp: one bridge's clock is every service's."""
        if self.inbox is None or self.upto_s == -math.inf:
            return
        late = self.inbox.late
        for name, state in self.inbox.take(self.upto_s):
            self.hear(name, state, state.t_s)
        if self.inbox.late != late:
            log.warning("%s %s for the tick at t=%.3f within %.1f s; not waiting for them until they send again",
                        STALL_WARNING, sorted(self.inbox.stalled), self.upto_s, self.inbox.wait_s)

    def hear(self, name: str, state: PeerState, now_s: float) -> None:
        if name == self.own:
            return
        x, y, z = (np.array(state.pos_m) - self.origin).tolist()      # the fleet's frame -> this vehicle's
        self.heard[name] = Heard(now_s, PeerState(state.t_s, (x, y, z), state.intent_mps, state.radius_m,
                                                  state.yields))
        if len(self.heard) > MAX_PEERS:
            oldest = min(self.heard, key=lambda k: self.heard[k].t_s)
            del self.heard[oldest]

    def to_fleet(self, pos_m: FloatArray) -> tuple[float, float, float]:
        """A position of this vehicle's local frame in the fleet's shared frame."""
        x, y, z = (np.asarray(pos_m, dtype=np.float64) + self.origin).tolist()
        return x, y, z

    def states(self) -> PeerStates:
        """Every peer heard, in name order (fresh or not: shared_obstacles drops the stale)."""
        hs = [self.heard[k] for k in sorted(self.heard)]
        if not hs:
            return PeerStates()
        return PeerStates(np.array([h.t_s for h in hs]), np.array([h.state.pos_m for h in hs]),
                          np.array([h.state.intent_mps for h in hs]), np.array([h.state.radius_m for h in hs]),
                          np.array([h.state.yields for h in hs], dtype=bool))

    def mask_at(self, now_s: float) -> PeerMask | None:
        """Where the fresh peers are at now_s, for telling the range returns of that moment that are a peer
        (None: no peer heard, every return is kept). Taken as a range message arrives, so that its returns,
        placed when the tick folds them in, are held to the peers as they were then."""
        self.sync()
        if not self.heard:
            return None
        sel, pos, _ = carried(self.states(), now_s, self.cfg)
        return PeerMask(pos, sel.radius_m + self.cfg.margin_m + self.match_m)

    def split(self, sensed: Obstacles, pos_m: FloatArray, intent_mps: FloatArray, radius_m: float,
              now_s: float) -> tuple[Obstacles, Obstacles, Obstacles, Steer | None]:
        """(the sensed obstacles that are not a fresh peer, the fresh peers for the planner at their reciprocal
        velocity, the same at their broadcast intent for the cruise speed limit, the cruise's steer: this
        vehicle's share of its conflicts, None where there are none)."""
        peers = self.states()
        if not len(peers):
            return sensed, Obstacles(), Obstacles(), None
        plan, limit, _ = shared_obstacles(pos_m, intent_mps, radius_m, now_s, peers, self.cfg)
        if len(plan) and len(sensed):
            # (K, P) horizontal distance from each sensed centre to each fresh peer
            gap = sensed.pos_m[:, None, :2] - limit.pos_m[None, :, :2]        # where the peer is (not looked ahead)
            own = (np.hypot(gap[..., 0], gap[..., 1]) <= (limit.radius_m + self.match_m)[None, :]).any(axis=1)
            if own.any():
                keep = ~own
                sensed = Obstacles(sensed.pos_m[keep], sensed.vel_mps[keep], sensed.radius_m[keep],
                                   sensed.half_height_m[keep])
        steer = steer_for(pos_m, intent_mps, radius_m, now_s, peers, self.cfg) if len(plan) else None
        return sensed, plan, limit, steer
