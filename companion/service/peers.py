"""The other vehicles of a fleet as the service hears them: each one's last shared state, and the obstacles it
makes for this tick (companion.planning.reciprocal: broadcast intent, each taking its half).

A peer's message (`companion/<vehicle>/state` on Zenoh, companion.core.wire.PeerState) is stamped with this
service's own clock when it arrives: two vehicles' clocks need not agree. Positions travel in the fleet's
shared frame: each vehicle's local frame lies at its `origin_m` in it ([fleet] origin_m). A peer silent for longer than
`peer_timeout_s` drops out of sharing; the scan still sees it, as any obstacle. While a peer is fresh, a
sensed obstacle within its hull (+ margin + match_m) is that peer seen by the rangefinder: it is left out,
so the peer counts once, at its broadcast velocity rather than one estimated from scans; the rangefinders'
returns off a fresh peer are dropped before tracking too (`not_peers`), or the tracker's memory of them
would linger behind the peer as a ghost that moves on the scans' estimate. The cruise takes this vehicle's
share of each conflict the planner left it in (`planes`, reciprocal.take_share).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray, Obstacles
from companion.core.wire import PeerState
from companion.planning.reciprocal import PeerStates, ReciprocalConfig, carried, shared_obstacles, steer_for

Steer = Callable[[FloatArray], FloatArray]     # Cruise.command's steer
MAX_PEERS = 64          # bounded whatever arrives: the longest silent goes first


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

    def not_peers(self, points_m: FloatArray, now_s: float) -> NDArray[np.bool_]:
        """Which of the range returns (K, 3) are not on a fresh peer: (K,) bool (True: keep it). A return
        within a peer's radius + margin + match_m horizontally (and as much + 0.5 m vertically) is the peer."""
        keep: NDArray[np.bool_] = np.ones(len(points_m), dtype=bool)
        if not self.heard or not len(points_m):
            return keep
        sel, pos, _ = carried(self.states(), now_s, self.cfg)
        rad = sel.radius_m + self.cfg.margin_m
        gap = points_m[:, None, :] - pos[None, :, :]                       # (K, P, 3)
        reach = (rad + self.match_m)[None, :]
        on = (np.hypot(gap[..., 0], gap[..., 1]) <= reach) & (np.abs(gap[..., 2]) <= reach + 0.5)
        keep &= ~on.any(axis=1)
        return keep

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
