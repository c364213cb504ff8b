"""Reciprocal avoidance between vehicles that share their state and intent (a fleet).

A peer that broadcasts its position and its intent (the velocity its planner chose last tick, as its
Zenoh state message carries) is a moving obstacle for APF-CC's collision cones. Were each vehicle to
avoid the other's broadcast velocity in full, both would swerve by the whole amount, then both see the
way clear and swerve back: they mirror each other. The reciprocal velocity obstacle idea (van den Berg,
Lin and Manocha, "Reciprocal Velocity Obstacles for real-time multi-agent navigation", ICRA 2008) and
its optimal form ORCA (van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance",
ISRR 2009) share the work instead: u, the smallest change of the relative velocity v_A - v_B that takes
it out of the collision cone, is split, each vehicle taking half.

Here that split is handed to the planner as the velocity it assumes for the peer: the peer is expected
to fly v_B - u/2 (its half), so the planner's own cone test (d_i |v| - v_o in the cone) asks this
vehicle for the other half, u/2, and the two changes together make u. A peer that does not take part
(it holds at its goal, or said it will not yield) is presented at its broadcast velocity: this
vehicle then takes the whole change.

The planner cannot always take its half: its candidates are a few directions, and each obstacle whose
cone a candidate falls in costs the same C. In a corridor every direction but along the walls points
into the cones of several wall pieces (the 2 m corridor-4: a 22.5 degree deflection costs four or five
pieces' cones, flying on into the peer one), so it flies on, the cruise limit brakes it, and two
vehicles stop nose to nose, where no cone steers any more. So the cruise takes the share as well
(`half_planes`, `take_share`: ORCA's own form): u from the two intents, which both vehicles compute
alike, gives this vehicle the half-plane (v - (v_A + u/2)) . n >= 0, n = u / |u|, and a wanted velocity
still in the peer's presented cone, with the contact due within `horizon_s` (ORCA's time horizon), is
moved by the least into it before the speed limit. A velocity the planner already took out of the cone
is left alone. The planner's copy of a peer is carried `lookahead_s` further along its intent than the
speed limit's: a peer flying away from this vehicle does not push back the candidate points 0.5 m ahead
of a vehicle that follows it in file (the limit keeps the peer where it is).

The cone is APF-CC's horizontal one (apf.py): apex at the relative velocity's origin, axis along the
line of sight a = p_B - p_A, half-angle asin(R / |a|), R = r_A + r_B, not truncated in time; for
|a| <= R it is the half-plane v . a > 0 (the planner's test in the same limit). u goes to the nearer
edge of the cone. Symmetry is broken by one deterministic rule: when the two edges are within
`tie_mps` of each other, u goes to the edge that turns the relative velocity clockwise, so that each
vehicle deflects to its own right (B's view is A's turned by pi: a -> -a, v -> -v, u -> -u, and
clockwise stays clockwise), as two walkers or ships keep right. The fleet's default tie (10 m/s, more
than two vehicles close at) makes every conflict a tie: always right. With the nearer edge (a tie of
1e-6 m/s) a near head-on flips sides as the two jitter across each other's line of sight, each flip
reversing both vehicles' halves. Exactly antisymmetric in floating
point: negating both inputs negates every intermediate, so A and B agree on u to the bit.

Pure functions, vectorised over peers (P). Planar: only x and y take part; u has no vertical part.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core.fields import Checked, bounded
from companion.core.state import FloatArray, Obstacles

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class ReciprocalConfig(Checked):
    """How a vehicle uses its peers' shared states.

    peer_timeout_s: a peer whose last message is older than this is dropped from sharing (it falls back
    to what the vehicle's own sensing says of it). tie_mps: edges of the cone within this of each other
    count as a tie (the right edge wins). margin_m: added to each peer's radius as the planner sees it
    (0.1 m: the best of 0, 0.1, 0.2, 0.3 in the fleet harness, docs/fleet.md).
    peer_share: the part of the avoidance a yielding peer is expected to take (0.5: ORCA's half; 0: none,
    each vehicle avoids the other's broadcast velocity in full). tie_mps 10: always the right edge.
    horizon_s: the cruise takes this vehicle's share of a conflict due within this (take_share; 0: never).
    lookahead_s: the planner's copy of a peer is carried this much further along its intent.
    (tie, horizon and lookahead: the best of a sweep over the fleet scenarios, docs/fleet.md.)
    """

    WHERE = "reciprocal"

    peer_timeout_s: float = bounded(0.5, 0, 60, unit="s", lo_open=True)
    tie_mps: float = bounded(10.0, 0, 10, unit="m/s")
    margin_m: float = bounded(0.1, 0, 10, unit="m")
    peer_share: float = bounded(0.5, 0, 1)
    horizon_s: float = bounded(2.0, 0, 60, unit="s")
    lookahead_s: float = bounded(0.3, 0, 5, unit="s")


@dataclass(frozen=True, slots=True)
class PeerStates:
    """The last message received from each of P peers (what `companion/<vehicle>/state` carries).

    t_s (P,) the time each was sent, pos_m (P, 3) the peer's position then, intent_mps (P, 3) the
    velocity its planner chose, radius_m (P,) its hull radius, yields (P,) whether it takes its half of
    an avoidance (False: it holds at its goal, or does not share the work).
    """

    t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    pos_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    intent_mps: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    radius_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    yields: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        p = self.t_s.shape[0]
        if self.t_s.shape != (p,) or self.radius_m.shape != (p,) or self.yields.shape != (p,):
            raise ValueError(f"peer t_s, radius_m and yields must be (P,) with P={p}")
        if self.pos_m.shape != (p, 3) or self.intent_mps.shape != (p, 3):
            raise ValueError(f"peer pos_m and intent_mps must be (P, 3), got {self.pos_m.shape} and "
                             f"{self.intent_mps.shape}")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def select(self, mask: BoolArray) -> PeerStates:
        return PeerStates(self.t_s[mask], self.pos_m[mask], self.intent_mps[mask], self.radius_m[mask],
                          self.yields[mask])


def fresh(t_s: FloatArray, now_s: float, timeout_s: float) -> BoolArray:
    """Which messages (sent at t_s (P,)) are no older than timeout_s at now_s: (P,) bool."""
    out: BoolArray = (now_s - t_s) <= timeout_s
    return out


def in_cone(rel_pos_m: FloatArray, rel_vel_mps: FloatArray, radius_m: FloatArray, eps: float = 0.0) -> BoolArray:
    """APF-CC's horizontal cone test (apf.py): R (v . a) > L |v . a'| + eps, L = sqrt(max(|a|^2 - R^2, 0)).

    rel_pos_m (P, 3) a = p_peer - p_self, rel_vel_mps (P, 3) v = v_self - v_peer, radius_m (P,) R; (P,) bool.
    """
    ax, ay = rel_pos_m[:, 0], rel_pos_m[:, 1]
    vx, vy = rel_vel_mps[:, 0], rel_vel_mps[:, 1]
    big_l = np.sqrt(np.maximum(ax * ax + ay * ay - radius_m * radius_m, 0.0))
    out: BoolArray = radius_m * (vx * ax + vy * ay) > big_l * np.abs(vx * ay - vy * ax) + eps
    return out


def required_change(rel_pos_m: FloatArray, rel_vel_mps: FloatArray, radius_m: FloatArray,
                    tie_mps: float = 1e-6) -> FloatArray:
    """u (P, 3): the smallest change of the relative velocity that leaves the collision cone; 0 outside it.

    rel_pos_m (P, 3) a = p_peer - p_self, rel_vel_mps (P, 3) v = v_self - v_peer, radius_m (P,) R = the
    two hulls' radii summed. The target is v projected onto the nearer edge ray of the cone (onto the
    apex where the projection falls behind it); for |a| <= R the cone is the half-plane v . a > 0 and u
    removes the closing component. Edges within tie_mps: the clockwise (right) one.
    """
    p = rel_pos_m.shape[0]
    u = np.zeros((p, 3))
    if p == 0:
        return u
    ax, ay = rel_pos_m[:, 0], rel_pos_m[:, 1]
    vx, vy = rel_vel_mps[:, 0], rel_vel_mps[:, 1]
    d = np.hypot(ax, ay)
    inside = in_cone(rel_pos_m, rel_vel_mps, radius_m)
    safe_d = np.maximum(d, 1e-12)
    hx, hy = ax / safe_d, ay / safe_d                                   # the line of sight, unit
    sin_a = np.minimum(radius_m / safe_d, 1.0)
    cos_a = np.sqrt(np.maximum(1.0 - sin_a * sin_a, 0.0))
    # the edges: the line of sight turned by +alpha (left, counter-clockwise) and -alpha (right)
    lx, ly = hx * cos_a - hy * sin_a, hx * sin_a + hy * cos_a
    rx, ry = hx * cos_a + hy * sin_a, -hx * sin_a + hy * cos_a
    tl = np.maximum(vx * lx + vy * ly, 0.0)
    tr = np.maximum(vx * rx + vy * ry, 0.0)
    dlx, dly = tl * lx - vx, tl * ly - vy
    drx, dry = tr * rx - vx, tr * ry - vy
    left = np.hypot(dlx, dly) < np.hypot(drx, dry) - tie_mps
    ux, uy = np.where(left, dlx, drx), np.where(left, dly, dry)
    overlap = d <= radius_m                                             # the half-plane v . a > 0
    closing = vx * hx + vy * hy
    ux = np.where(overlap, -closing * hx, ux)
    uy = np.where(overlap, -closing * hy, uy)
    u[:, 0] = np.where(inside, ux, 0.0)
    u[:, 1] = np.where(inside, uy, 0.0)
    return u


def reciprocal_velocity(pos_m: FloatArray, intent_mps: FloatArray, peer_pos_m: FloatArray,
                        peer_vel_mps: FloatArray, radius_m: FloatArray, yields: BoolArray,
                        tie_mps: float = 1e-6, share: float = 0.5) -> FloatArray:
    """The velocity (P, 3) to present each peer with: v_B - share u where the peer yields, v_B where not.

    pos_m (3,) and intent_mps (3,) this vehicle's position and chosen velocity; peer_pos_m, peer_vel_mps
    (P, 3); radius_m (P,) the cone's R (this hull + the peer's); yields (P,) bool; share 0.5: ORCA's half."""
    u = required_change(peer_pos_m - pos_m, intent_mps - peer_vel_mps, radius_m, tie_mps)
    out: FloatArray = peer_vel_mps - np.where(yields[:, None], share * u, 0.0)
    return out


def carried(peers: PeerStates, now_s: float, cfg: ReciprocalConfig) -> tuple[PeerStates, FloatArray, BoolArray]:
    """The fresh peers (no older than peer_timeout_s), their positions carried along their intents to now_s
    (P', 3), and the fresh mask over all P."""
    keep = fresh(peers.t_s, now_s, cfg.peer_timeout_s)
    sel = peers.select(keep)
    age = np.maximum(now_s - sel.t_s, 0.0)
    return sel, sel.pos_m + sel.intent_mps * age[:, None], keep


def shared_obstacles(pos_m: FloatArray, intent_mps: FloatArray, robot_radius_m: float, now_s: float,
                     peers: PeerStates, cfg: ReciprocalConfig) -> tuple[Obstacles, Obstacles, BoolArray]:
    """The fresh peers as obstacles: (for the planner, for the speed limit, fresh mask (P,)).

    Each fresh peer is a sphere of its radius (+ margin_m) at its broadcast position carried forward
    along its intent to now_s (the planner's copy lookahead_s further). The planner's copy moves at the
    reciprocal velocity (reciprocal_velocity: the peer's half of the avoidance taken off), the speed
    limit's at the broadcast intent itself (what the peer will fly). Stale peers (older than
    peer_timeout_s) are left out: the caller sees them as its sensing does.
    """
    sel, at, keep = carried(peers, now_s, cfg)
    rad = sel.radius_m + cfg.margin_m
    vel = reciprocal_velocity(pos_m, intent_mps, at, sel.intent_mps, rad + robot_radius_m, sel.yields, cfg.tie_mps,
                              cfg.peer_share)
    ahead = at + sel.intent_mps * cfg.lookahead_s
    return (Obstacles(ahead, vel, rad.copy(), rad.copy()), Obstacles(at, sel.intent_mps.copy(), rad.copy(), rad.copy()),
            keep)


@dataclass(frozen=True, slots=True)
class HalfPlanes:
    """This vehicle's share of its K conflicts, ORCA's half-planes: a velocity v has taken its share of conflict
    k when (v - point_mps[k]) . normal[k] >= 0. The peer as the planner sees its conflict: rel_pos_m (K, 3)
    from this vehicle, at vel_mps (K, 3) (its reciprocal velocity), the cone's radius_m (K,) R; horizon_s."""

    point_mps: FloatArray
    normal: FloatArray
    rel_pos_m: FloatArray
    vel_mps: FloatArray
    radius_m: FloatArray
    horizon_s: float

    def __len__(self) -> int:
        return int(self.point_mps.shape[0])


def half_planes(pos_m: FloatArray, intent_mps: FloatArray, robot_radius_m: float, now_s: float, peers: PeerStates,
                cfg: ReciprocalConfig) -> HalfPlanes:
    """The half-planes of this vehicle (at pos_m, its intent intent_mps) for its fresh peers in conflict.

    u is required_change of the two intents' relative velocity, the one both vehicles compute (negated);
    this vehicle's point is its intent plus its part of u (1 - peer_share where the peer yields, all of it
    where not), the normal u's direction. Peers as shared_obstacles takes them (fresh, carried to now_s)."""
    sel, at, _ = carried(peers, now_s, cfg)
    if not len(sel):
        z = np.zeros((0, 3))
        return HalfPlanes(z, z, z, z, np.zeros(0), cfg.horizon_s)
    rel = at - pos_m
    big_r = sel.radius_m + cfg.margin_m + robot_radius_m
    u = required_change(rel, intent_mps - sel.intent_mps, big_r, cfg.tie_mps)
    size = np.hypot(u[:, 0], u[:, 1])
    on = size > 1e-9
    share = np.where(sel.yields, cfg.peer_share, 0.0)[:, None]
    return HalfPlanes(intent_mps + (1.0 - share[on]) * u[on], u[on] / size[on][:, None], rel[on],
                      sel.intent_mps[on] - share[on] * u[on], big_r[on], cfg.horizon_s)


def contact_s(rel_pos_m: FloatArray, rel_vel_mps: FloatArray, radius_m: FloatArray) -> FloatArray:
    """When (P,) the horizontal distance |a - v t| first comes to R (0 when it is already within, inf never)."""
    ax, ay = rel_pos_m[:, 0], rel_pos_m[:, 1]
    vx, vy = rel_vel_mps[:, 0], rel_vel_mps[:, 1]
    av, vv, aa, rr = ax * vx + ay * vy, vx * vx + vy * vy, ax * ax + ay * ay, radius_m * radius_m
    disc = av * av - vv * (aa - rr)
    t = (av - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(vv, 1e-12)
    out: FloatArray = np.where(aa <= rr, 0.0, np.where((disc >= 0.0) & (av > 0.0), t, np.inf))
    return out


def take_share(vel_mps: FloatArray, planes: HalfPlanes, passes: int = 3) -> FloatArray:
    """vel_mps (3,), the velocity the cruise wants, moved by the least into the half-plane of each conflict it
    is still in (the planner's presented cone, contact within the horizon): the worst first, a few passes;
    then no faster than it was. The cruise's speed limit comes after this."""
    v = np.array(vel_mps, dtype=np.float64)
    if not len(planes):
        return v
    for _ in range(passes):
        short = ((planes.point_mps - v) * planes.normal).sum(axis=1)
        rel_v = v[None, :] - planes.vel_mps
        live = in_cone(planes.rel_pos_m, rel_v, planes.radius_m)
        live &= contact_s(planes.rel_pos_m, rel_v, planes.radius_m) <= planes.horizon_s
        short = np.where(live, short, 0.0)
        i = int(np.argmax(short))
        if short[i] <= 1e-9:
            break
        v += short[i] * planes.normal[i]
    top, now = float(np.linalg.norm(vel_mps)), float(np.linalg.norm(v))
    return v * (top / now) if now > top > 0 else v


def steer_for(pos_m: FloatArray, intent_mps: FloatArray, robot_radius_m: float, now_s: float, peers: PeerStates,
              cfg: ReciprocalConfig) -> Callable[[FloatArray], FloatArray] | None:
    """The cruise's steer (Cruise.command): this vehicle's share of its conflicts with the fresh peers, by
    take_share over their half_planes; None where there are none (or cfg.horizon_s is 0)."""
    if not len(peers) or cfg.horizon_s <= 0:
        return None
    planes = half_planes(pos_m, intent_mps, robot_radius_m, now_s, peers, cfg)
    return functools.partial(take_share, planes=planes) if len(planes) else None
