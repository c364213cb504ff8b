"""The fleet harness: several vehicles in one world, in the fast harness (`companion fleet --sim kinematic`).

Every vehicle is the fast harness's own (companion.vehicle.model's QuadModel under its PositionController,
at the harness's physics rate), with its own planner instance, cruise governor and escape, as one
`companion run` each would fly it. The static world is seen as harness.fly sees it (obstacle_view).
The other vehicles are moving obstacles, in one of two ways per peer:

- shared (sharing on, the default): each vehicle broadcasts at `share_hz` its position, its intent (the
  velocity its cruise governor chose last tick, what its Zenoh state message would carry), its hull
  radius and whether it yields (not when holding at its goal). Messages arrive after `share_latency_s`.
  A fresh peer (companion.planning.reciprocal: no older than `peer_timeout_s`) is a sphere of its radius
  carried along its intent, presented to the planner at the reciprocal velocity (ORCA's half split) and
  to the speed limit at its intent; the cruise takes this vehicle's share of each conflict the planner left
  it in (reciprocal.take_share).
- scanned (sharing off, and for any peer whose message is stale): as the harness presents sensed
  obstacles, at the true position (sampled every 1 / `scan_hz`, carried forward), with a velocity
  estimated from successive positions as the service's tracker does (the same low-pass, velocity_alpha,
  and the same still_mps below which it is zero). No intent, no reciprocity; the peer's identity is
  known (no association errors, which the real tracker can make).
Either way a peer's radius as the planner sees it is its hull radius plus ReciprocalConfig.margin_m, and
the escape from local minima watches the static world only (a stall behind a peer is a wait).

Collisions: two vehicles whose centres come closer than the sum of their collision radii, and a vehicle
touching a static obstacle or the ground (as the harness counts it). A vehicle that collides leaves the
flight there (the single harness ends a flight at its first contact); the others fly on. A vehicle that
reaches its goal holds there (still in the world, not yielding) until all have arrived or the time is up.
Per-vehicle metrics are compute_metrics over its flight until it arrived or collided; its closest
approach counts the peers (centre distance less the peer's collision radius) as well as the obstacles.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import FleetConfig as ServiceFleetConfig
from companion.core.fields import Checked, Rule, bounded
from companion.core.state import FloatArray, Obstacles, Setpoint, concat_obstacles
from companion.eval.harness import HarnessConfig, contacts, obstacle_view
from companion.eval.metrics import Metrics, compute_metrics
from companion.guidance.guidance import Failed, Guidance, PeerView
from companion.perception.tracker import TrackerConfig
from companion.planning import Planner, RatePlanner
from companion.planning.cruise import CRUISE
from companion.planning.reciprocal import PeerStates, ReciprocalConfig, shared_obstacles, steer_for
from companion.vehicle.airframe import load_airframe
from companion.vehicle.model import PositionController, QuadModel
from companion.world.scenario import FleetScenario
from companion.world.shapes import World

# the fleet's defaults: the planner at the service's rate (rate_hz 50) and 1.2 m/s cruise, the best of
# 240/50 Hz x 1.0/1.2/1.5 m/s on circle-swap-2/4/8, crossing-2 and circle-swap-4-pole (docs/fleet.md)
FLEET_HARNESS = HarnessConfig(planner_hz=50.0, cruise_speed_mps=ServiceFleetConfig().cruise_speed_mps)


@dataclass(frozen=True, slots=True)
class FleetConfig(Checked):
    """share: peers broadcast state and intent (False: scan-only). share_hz: broadcast rate (the service's
    tick rate); scan_hz: how often sensing refreshes a scanned peer (the service's scan_hz)."""

    WHERE = "fleet"
    RULES = (
        Rule("harness.setpoint_mode", lambda c: c.harness.setpoint_mode == CRUISE,
             "must be cruise: fleets fly cruise only"),
        Rule("share_hz", lambda c: c.share_hz <= c.harness.physics_hz,
             "must be at most harness.physics_hz={harness.physics_hz:g}"),
        Rule("scan_hz", lambda c: c.scan_hz <= c.harness.physics_hz,
             "must be at most harness.physics_hz={harness.physics_hz:g}"),
    )

    harness: HarnessConfig = field(default_factory=lambda: FLEET_HARNESS)
    share: bool = True
    share_hz: float = bounded(50.0, 0, math.inf, unit="Hz", lo_open=True)
    share_latency_s: float = bounded(0.0, 0, 10, unit="s")
    scan_hz: float = bounded(20.0, 0, math.inf, unit="Hz", lo_open=True)
    reciprocal: ReciprocalConfig = field(default_factory=ReciprocalConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)


@dataclass(slots=True)
class FleetResult:
    """One fleet flight. pos_m (T, N, 3) per physics step (a vehicle that collided stays where it hit);
    end_index (N,) the step each vehicle's own flight ended (arrival, contact, or the last step)."""

    scenario: FleetScenario
    t_s: FloatArray
    pos_m: FloatArray
    end_index: list[int]
    reached: list[bool]
    collided: list[bool]
    collisions: int
    min_separation_m: float | None
    makespan_s: float | None
    metrics: list[Metrics]
    planner_ticks: int
    wall_s: float
    sim_s: float
    share: bool

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.scenario.vehicles]

    @property
    def all_reached(self) -> bool:
        return all(self.reached)

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def tick_us_per_vehicle(self) -> float:
        """Wall time of the whole loop (planning, physics, collision tests) per vehicle per planner tick."""
        n = self.planner_ticks * len(self.scenario.vehicles)
        return 1e6 * self.wall_s / n if n else math.nan

    def as_json(self, sim: str = "kinematic") -> dict[str, Any]:
        """The `companion fleet` JSON: exactly these keys."""
        return {"scenario": self.scenario.name, "sim": sim, "vehicles": len(self.scenario.vehicles),
                "all_reached": self.all_reached, "collisions": self.collisions,
                "min_separation_m": self.min_separation_m, "makespan_s": self.makespan_s,
                "per_vehicle": [{"name": n, **m.as_dict()} for n, m in zip(self.names, self.metrics, strict=True)]}


def separation(pos: FloatArray, alive: NDArray[np.bool_], col_r: float, world: World,
               centres: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centre distances between the vehicles still in the flight, (N, N) (inf for a vehicle with itself and
    for a retired one), and each vehicle's clearance (N,): to its nearest peer's hull or obstacle surface."""
    sep = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    np.fill_diagonal(sep, np.inf)
    sep[~alive[:, None] | ~alive[None, :]] = np.inf
    clear = sep - col_r
    if len(world):
        clear = np.concatenate([clear, world.surface_distance(pos, centres)], axis=1)
    return sep, clear.min(axis=1)


def retire(hit_pair: NDArray[np.bool_], hit_world: NDArray[np.bool_], alive: NDArray[np.bool_],
           reached_at: NDArray[np.int_], end_at: NDArray[np.int_], step: int) -> tuple[int, NDArray[np.bool_]]:
    """Vehicles that collided at `step` leave the flight: hit_pair (N, N) upper-triangular pairs, hit_world
    (N,) contacts with the world. Updates alive, reached_at and end_at in place; returns (collisions, the
    vehicles that left (N,))."""
    a, b = np.nonzero(hit_pair)
    out = hit_world.copy()
    out[a] = out[b] = True
    alive[out] = False
    reached_at[out] = -1
    end_at[out] = step
    return len(a) + int(hit_world.sum()), out


@dataclass(frozen=True, slots=True)
class _Broadcast:
    """One round of state messages, sent at t_s by the vehicles `sender` (K,), received at arrive_s by all:
    pos_m (K, 3), intent_mps (K, 3), yields (K,)."""

    arrive_s: float
    t_s: float
    sender: NDArray[np.intp]
    pos_m: FloatArray
    intent_mps: FloatArray
    yields: NDArray[np.bool_]


class _Scan:
    """What sensing knows of every vehicle: its position at the last scan and a velocity estimated from
    successive scans (the tracker's low-pass and still threshold). Arrays over vehicles (N, 3)."""

    __slots__ = ("alpha", "pos", "seen", "still", "t", "vel")

    def __init__(self, cfg: TrackerConfig, n: int) -> None:
        self.alpha, self.still = cfg.velocity_alpha, cfg.still_mps
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.t = -math.inf
        self.seen = False

    def update(self, t_s: float, pos_m: FloatArray) -> None:
        if self.seen and t_s > self.t:
            v = (pos_m - self.pos) / (t_s - self.t)
            self.vel = (1.0 - self.alpha) * self.vel + self.alpha * v
        self.pos, self.t, self.seen = pos_m.copy(), t_s, True

    def obstacles(self, idx: list[int], t_s: float, radius_m: FloatArray) -> Obstacles:
        vel = self.vel[idx].copy()
        vel[np.linalg.norm(vel, axis=1) < self.still] = 0.0
        r = radius_m[idx].copy()
        return Obstacles(self.pos[idx] + vel * (t_s - self.t), vel, r, r.copy())


def fly_fleet(scenario: FleetScenario, planners: Sequence[Planner], config: FleetConfig | None = None
              ) -> FleetResult:
    """Fly every vehicle of `scenario` at once, vehicle i with planners[i] (one instance each)."""
    cfg = (config or FleetConfig()).validate()
    h = cfg.harness
    n = len(scenario.vehicles)
    if len(planners) != n:
        raise ValueError(f"fleet: {n} vehicles need {n} planners, got {len(planners)}")
    if any(isinstance(p, RatePlanner) for p in planners):
        raise ValueError("fleet: attitude-rate planners (gnn) are not flown in fleets; use a direction planner")
    af = load_airframe(h.airframe)
    world = scenario.world()
    seen_as = obstacle_view(world, h.piece_m)
    dt = 1.0 / h.physics_hz
    max_t = h.max_time_s or scenario.max_time_s
    n_max = math.ceil(max_t * h.physics_hz)
    starts, goals = scenario.starts_m, scenario.goals_m
    models = [QuadModel(af, starts[k]) for k in range(n)]
    ctrls = [PositionController(af) for _ in range(n)]
    guides = [Guidance(p, af, h.guidance()) for p in planners]
    hull = np.array([g.radius_m for g in guides])
    col_r = af.collision_radius_m
    sps: list[Setpoint | None] = [None] * n
    tracks: list[tuple[FloatArray | None, FloatArray | None]] = [(starts[k].copy(), None) for k in range(n)]
    intent = np.zeros((n, 3))
    compute: list[list[float]] = [[] for _ in range(n)]
    pos_hist = np.empty((n_max + 1, n, 3))
    clear_hist = np.full((n_max + 1, n), np.inf)
    alive = np.ones(n, dtype=bool)
    reached_at = np.full(n, -1)
    end_at = np.full(n, -1)
    holding = np.zeros(n, dtype=bool)
    scan = _Scan(cfg.tracker, n)
    inbox = PeerStates(np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3)), hull, np.zeros(n, dtype=bool))  # latest
    has_msg = np.zeros(n, dtype=bool)
    queue: deque[_Broadcast] = deque()
    next_tick, next_share, next_scan = 0.0, 0.0, 0.0
    per_tick, per_share, per_scan = h.physics_hz / h.planner_hz, h.physics_hz / cfg.share_hz, h.physics_hz / cfg.scan_hz
    rc = cfg.reciprocal
    pair_r = 2.0 * col_r
    collisions = 0
    min_sep = math.inf
    ticks = 0
    moving = world.has_moving
    centres = world.start_m
    static_seen = seen_as(world.start_m, world.velocities(0.0)) if len(world) else Obstacles()
    wall0 = time.perf_counter()
    i = 0
    while True:
        t = i * dt
        pos = np.array([m.pos for m in models])
        pos_hist[i] = pos
        if moving:
            centres = world.centres(t)
        # arrivals, then contacts among the vehicles still flying
        d_goal = np.linalg.norm(pos - goals, axis=1)
        new = alive & (reached_at < 0) & (d_goal <= scenario.goal_tolerance_m)
        reached_at[new] = i
        end_at[new] = i
        sep, clear = separation(pos, alive, col_r, world, centres)
        if n > 1:
            min_sep = min(min_sep, float(sep.min()))
        clear_hist[i] = np.where(alive, clear, clear_hist[i - 1] if i else np.inf)
        hit_pair = np.triu(sep < pair_r)
        hit_world = alive & contacts(world, pos, centres, col_r)
        if hit_pair.any() or hit_world.any():
            n_hit, out = retire(hit_pair, hit_world, alive, reached_at, end_at, i)
            collisions += n_hit
            has_msg[out] = False
        if not alive.any() or bool(np.all(~alive | (reached_at >= 0))) or i >= n_max:
            break
        if i >= next_tick:
            t_tick = next_tick * dt          # the tick's own time: it runs at the first physics step from then on
            next_tick += per_tick
            ticks += 1
            if cfg.share and i >= next_share:
                next_share += per_share
                live = np.flatnonzero(alive)
                queue.append(_Broadcast(t + cfg.share_latency_s, t, live, pos[live], intent[live].copy(),
                                        ~holding[live]))
            while queue and queue[0].arrive_s <= t + 1e-12:
                msg = queue.popleft()
                keep = alive[msg.sender]
                who = msg.sender[keep]
                inbox.t_s[who], inbox.pos_m[who], inbox.intent_mps[who] = msg.t_s, msg.pos_m[keep], msg.intent_mps[keep]
                inbox.yields[who] = msg.yields[keep]
                has_msg[who] = True
            if i >= next_scan:
                next_scan += per_scan
                scan.update(t, pos)
            for k in np.flatnonzero(alive).tolist():
                state = models[k].vehicle_state(t)
                others = alive.copy()
                others[k] = False
                world_seen = seen_as(centres, world.velocities(t)) if moving else static_seen
                plan_parts: list[Obstacles] = []
                limit_parts: list[Obstacles] = []
                guard_parts: list[Obstacles] = []
                stale = others
                steer = None
                if cfg.share:
                    got = others & has_msg
                    peers = inbox.select(got)
                    plan_obs, limit_obs, fresh = shared_obstacles(state.pos_m, intent[k], float(hull[k]), t, peers, rc)
                    plan_parts.append(plan_obs)
                    limit_parts.append(limit_obs)
                    if len(plan_obs):
                        steer = steer_for(state.pos_m, intent[k], float(hull[k]), t, peers, rc)
                    stale = others.copy()
                    stale[np.flatnonzero(got)[fresh]] = False
                if stale.any():
                    scanned = scan.obstacles(np.flatnonzero(stale).tolist(), t, hull + rc.margin_m)
                    plan_parts.append(scanned)
                    limit_parts.append(scanned)
                    guard_parts.append(scanned)
                view = (PeerView(concat_obstacles(plan_parts), concat_obstacles(limit_parts), steer,
                                 concat_obstacles(guard_parts) if guard_parts else None) if plan_parts else None)
                cmd = guides[k].step(t_tick, state, world_seen, goals[k], sps[k], peers=view)
                compute[k].append(cmd.compute_us)
                if isinstance(cmd, Failed):
                    if cmd.error is not None:
                        raise cmd.error
                    sps[k] = None
                    tracks[k] = (state.pos_m, None)
                    intent[k] = 0.0
                    holding[k] = False
                    continue
                sps[k] = cmd.sp
                tracks[k] = (cmd.pos_m, cmd.vel_mps)
                intent[k] = cmd.vel_mps
                holding[k] = cmd.arrived
        for k in np.flatnonzero(alive).tolist():
            m = models[k]
            m.step(ctrls[k].command(m, tracks[k][0], tracks[k][1], dt), dt)
        i += 1
    wall = time.perf_counter() - wall0
    last = i
    end_at[end_at < 0] = last
    ts: FloatArray = np.arange(last + 1, dtype=np.float64) * dt
    reached = [bool(r >= 0) for r in reached_at]
    collided = [bool(not alive[k] and reached_at[k] < 0) for k in range(n)]
    metrics = []
    for k in range(n):
        e = int(end_at[k]) + 1
        metrics.append(compute_metrics(ts[:e], pos_hist[:e, k], clear_hist[:e, k], reached=reached[k],
                                       collided=collided[k], compute_us=np.asarray(compute[k])))
    makespan = float(reached_at.max()) * dt if all(reached) else None
    return FleetResult(scenario, ts, pos_hist[:last + 1], [int(e) for e in end_at], reached, collided, collisions,
                       min_sep if math.isfinite(min_sep) else None, makespan, metrics, ticks, wall, float(ts[-1]),
                       cfg.share)
