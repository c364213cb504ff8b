"""The planned part of a tick: perceive (the tracker, local-minimum escape), plan, and shape the planner's
setpoint into the command that is sent (the cruise governor, design.md section 6).

The planner, the cruise path and the escape's virtual obstacles have memory; the Pilot keeps it, and the
failsafe policy (companion.service.decision) says when to reset it. A planner that raises or gives
non-finite output is a Reason, never an exception out of the tick.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import ServiceConfig
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState, concat_obstacles
from companion.planning import PlannerInputError, make_planner
from companion.planning.base import CollectiveThrust, Planner, RatePlanner, StatefulPlanner
from companion.planning.cruise import cruise_for, escape_for
from companion.service.decision import Planned, Reason
from companion.service.fusion import Snapshot, VehicleView
from companion.service.peers import PeerTable
from companion.vehicle.airframe import load_airframe

log = logging.getLogger("companion")
SNAPSHOT_EVERY_S = 1.0      # a planner with memory logs its state this often: a rotated log replays from there


@dataclass(frozen=True, slots=True)
class PlanInputs:
    """What the planner was given on a planned tick (the flight log's tick record)."""

    state: VehicleState
    obstacles: Obstacles
    goal_m: FloatArray
    prev: Setpoint | None
    compute_us: float
    planner_state: dict[str, Any] | None


class Pilot:
    """One service run's planner with its cruise governor and local-minimum escape."""

    def __init__(self, cfg: ServiceConfig) -> None:
        p = cfg.planner
        self.spec = {"name": p.name, "preset": p.preset, "params": dict(p.params), "model": p.model,
                     "grid": p.grid}
        self.planner = make_planner(p.name, p.preset or None, dict(p.params) or None, p.model or None,
                                    p.grid or None)
        self.rates = isinstance(self.planner, RatePlanner)        # GNN: SET_ATTITUDE_TARGET
        # cruise (the default): the planner's direction at a speed that can stop short of what it sees
        af = load_airframe(cfg.airframe)
        cruising = p.setpoint_mode == "cruise"
        # a fleet flies its own cruise speed unless one is set (cruise_speed_mps 0: the airframe's, or the fleet's)
        fleet = cfg.fleet.enabled and cfg.cruise_speed_mps <= 0
        speed = cfg.fleet.cruise_speed_mps if fleet else cfg.cruise_speed_mps
        self.cruise = cruise_for(self.planner, af, speed, cfg.cruise) if cruising else None
        self.escape = escape_for(self.planner, af, cfg.escape) if cruising else None
        self.name = p.name
        self.rate_hz = cfg.rate_hz
        self.range_timeout_s = cfg.failsafe.range_timeout_s
        self._cruise_t: float | None = None
        self._snap_t = -float("inf")
        # a fleet: the other vehicles' shared states (companion.service.peers), heard on Zenoh
        f = cfg.fleet
        self.peers = (PeerTable(cfg.vehicle, f.reciprocal(), f.match_m, f.origin_m) if f.enabled and not self.rates
                      else None)
        self.radius_m = self.cruise.radius if self.cruise is not None else af.collision_radius_m

    def intent_mps(self, state: VehicleState) -> FloatArray:
        """The velocity this vehicle means to fly: its last command's (what a fleet's peers are told)."""
        vel = self.cruise.vel if self.cruise is not None else None
        return state.vel_mps.copy() if vel is None else vel.copy()

    @property
    def planner(self) -> Planner:
        return self._planner

    @planner.setter
    def planner(self, planner: Planner) -> None:
        self._planner = planner
        self.thrust: CollectiveThrust | None = planner if isinstance(planner, CollectiveThrust) else None
        self.stateful: StatefulPlanner | None = planner if isinstance(planner, StatefulPlanner) else None

    def restart_path(self) -> None:
        """The next planned tick starts a new cruise path from where the vehicle is then."""
        self._cruise_t = None
        if self.cruise is not None:
            self.cruise.reset()

    def new_goal(self) -> None:
        self.restart_path()
        if self.escape is not None:
            self.escape.reset()

    def after(self, flying: bool) -> None:
        """A tick that did not fly its plan (a failsafe, a hold, arrived): the path starts again, the escape
        holds its virtual obstacles."""
        if not flying:
            self.restart_path()
            if self.escape is not None:
                self.escape.hold()

    def fly(self, snap: Snapshot, view: VehicleView, goal_m: FloatArray, prev: Setpoint | None,
            quiet: bool) -> tuple[Planned | Reason, PlanInputs | None]:
        """Plan this tick: the command, or why there is none (quiet: a planner error already said)."""
        t, state = snap.t_s, snap.state
        sensed = obstacles = view.tracker.obstacles(t, float(state.pos_m[2]))
        peers_plan = peers_limit = steer = None
        if self.peers is not None:               # a fleet's vehicles: from their messages, not the scan
            sensed, peers_plan, peers_limit, steer = self.peers.split(sensed, state.pos_m, self.intent_mps(state),
                                                                      self.radius_m, t)
            obstacles = sensed
        if self.escape is not None:              # virtual obstacles where progress stalled (local minima)
            # (waiting behind a peer is no local minimum: the escape watches the world without them)
            if self.escape.update(t, view.pos_m, goal_m, sensed):
                log.info("no progress toward the goal for %.1f s: virtual obstacle %d placed",
                         self.escape.cfg.stall_s, len(self.escape.centres))
            obstacles = self.escape.augment(sensed, float(goal_m[2]))
        if peers_plan is not None and peers_limit is not None and len(peers_plan):
            obstacles, sensed = concat_obstacles([obstacles, peers_plan]), concat_obstacles([sensed, peers_limit])
        if self.rates:                        # the GNN's DVZ is cast on the sensed points themselves
            obstacles = dataclasses.replace(obstacles, points_m=view.sensed_points(t, self.range_timeout_s))
        snap_state = None
        if self.stateful is not None and t - self._snap_t >= SNAPSHOT_EVERY_S:   # a planner with memory
            snap_state, self._snap_t = self.stateful.snapshot(), t                 # logged: replay starts here
        c0 = time.perf_counter_ns()
        try:
            sp = self.planner.plan(state, obstacles, goal_m, prev)
        except Exception as exc:              # bad input (PlannerInputError) or a planner bug: hold, never crash
            if not isinstance(exc, PlannerInputError) and not quiet:
                log.exception("planner %s failed", self.name)
            return Reason.PLANNER_ERROR, None
        us = (time.perf_counter_ns() - c0) / 1000.0
        inputs = PlanInputs(state, obstacles, goal_m, prev, us, snap_state)
        if not (np.isfinite(sp.pos_m).all() and np.isfinite(sp.vel_mps).all()):
            return Reason.NON_FINITE, inputs
        pos, vel = sp.pos_m, sp.vel_mps
        if self.cruise is not None and not sp.arrived:
            dt = 1.0 / self.rate_hz if self._cruise_t is None else t - self._cruise_t   # a new path: one tick
            self._cruise_t = t
            c = self.cruise.command(state, sensed, goal_m, sp, dt, steer)
            pos, vel = c.pos_m, c.vel_mps
        return Planned(sp, pos, vel), inputs
