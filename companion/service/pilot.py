"""The planned part of a tick: the tracked obstacles, a fleet's peers and the goal into the one guidance
pipeline (companion.guidance: escape, planner, cruise, clearance guard), and what came out as the service's
Planned or the failsafe Reason it is.

The Pilot also keeps what guidance brakes with up to date: the configured response, the one the autopilot's
parameters imply (read by the stream requests) and the one measured in flight (a ResponseMeter fed each
flying tick with the velocity sent and the one the autopilot reported: the position targets' pull is the
autopilot's business, its gain not known until read); the most conservative is flown, and a change of it is
logged. A planner that raises or gives non-finite output is a Reason, never an exception out of the tick.

With a depth camera ([perception.depth] enabled) the guard is given what the camera has seen
(`limit_unseen`: nothing at all before its first frame) and the heading held turns toward the planner's
direction at the airframe's yaw rate (`yaw_to_look`, companion.guidance.look).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from companion.config import ServiceConfig
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.guidance.guidance import Command, Failed, Guidance, GuidanceConfig, PeerView
from companion.guidance.look import Look
from companion.guidance.response import Response, ResponseMeter, from_limits
from companion.mavlink.dialect import Dialect
from companion.perception.view import SeenView, Sight
from companion.planning import AUTO, BY_DATA, make_planner, resolve_planner
from companion.planning.base import CollectiveThrust, Planner, StatefulPlanner
from companion.service.decision import Planned, Reason
from companion.service.fusion import Snapshot, VehicleView
from companion.service.peers import PeerTable
from companion.vehicle.airframe import load_airframe

# the points' sources that are 3-D data (VehicleView.points), with how the log names them
THREE_D_SOURCES = (("depth_image", "a depth camera"), ("range_image", "a range image"), ("3d", "OBSTACLE_DISTANCE_3D"))
log = logging.getLogger("companion")
SNAPSHOT_EVERY_S = 1.0      # a planner with memory logs its state this often: a rotated log replays from there
MEASURE_EVERY_S = 1.0       # the measured response is worked out again this often
LOG_BRAKING_EVERY_S = 10.0  # a measured braking model's changes are logged at INFO at most this often


@dataclass(frozen=True, slots=True)
class PlanInputs:
    """What the planner was given on a planned tick (the flight log's tick record)."""

    state: VehicleState
    obstacles: Obstacles
    goal_m: FloatArray
    prev: Setpoint | None
    compute_us: float
    planner_state: dict[str, Any] | None


def guidance_config(cfg: ServiceConfig) -> GuidanceConfig:
    """The service's guidance settings (a fleet flies its own cruise speed unless one is set)."""
    fleet = cfg.fleet.enabled and cfg.cruise_speed_mps <= 0
    speed = cfg.fleet.cruise_speed_mps if fleet else cfg.cruise_speed_mps
    return GuidanceConfig(cfg.planner.setpoint_mode, speed, cfg.cruise, cfg.escape, 1.0 / cfg.rate_hz)


class Pilot:
    """One service run's guidance, its fleet peers and what it brakes with."""

    def __init__(self, cfg: ServiceConfig) -> None:
        p = cfg.planner
        self.auto = p.name == AUTO                   # the planner follows the range data heard (three_d_heard)
        name = resolve_planner(p.name, 2)
        self._params, self._preset = dict(p.params), p.preset     # (a preset is parameters for either)
        # the flight log's planner (each tick record carries it, so replay follows a switch); changed in place
        self.spec = {"name": name, "preset": p.preset, "params": dict(p.params), "model": p.model, "grid": p.grid}
        planner = make_planner(name, p.preset or None, dict(p.params) or None, p.model or None, p.grid or None)
        af = load_airframe(cfg.airframe)
        self.guidance = Guidance(planner, af, guidance_config(cfg))
        # a depth camera's limited view: the guard bounds unseen space, the heading looks where the path goes
        depth = cfg.perception.depth
        self.limit_unseen = depth.enabled and depth.limit_unseen
        self.look = Look(af.max_yaw_rate_rad_s, 1.0 / cfg.rate_hz) if depth.enabled and depth.yaw_to_look else None
        self.planner = planner
        self.rates = self.guidance.rates             # GNN: SET_ATTITUDE_TARGET
        self.name = name
        self.range_timeout_s = cfg.failsafe.range_timeout_s
        self._snap_t = -float("inf")
        self._measure_t = -float("inf")
        self._logged_t = -float("inf")
        self.meter = ResponseMeter()
        self.read: Response | None = None
        self.measured: Response | None = None
        # a fleet: the other vehicles' shared states (companion.service.peers), heard on Zenoh
        f = cfg.fleet
        self.peers = (PeerTable(cfg.vehicle, f.reciprocal(), f.match_m, f.origin_m) if f.enabled and not self.rates
                      else None)
        self.radius_m = self.guidance.radius_m
        self._said = False                           # the braking model is logged once the autopilot is heard

    @property
    def cruise(self) -> Any:
        return self.guidance.cruise

    @property
    def planner(self) -> Planner:
        return self._planner

    @planner.setter
    def planner(self, planner: Planner) -> None:
        self._planner = planner
        self.guidance.planner = planner
        self.thrust: CollectiveThrust | None = planner if isinstance(planner, CollectiveThrust) else None
        self.stateful: StatefulPlanner | None = planner if isinstance(planner, StatefulPlanner) else None

    def three_d_heard(self, view: VehicleView) -> None:
        """With planner auto, the first 3-D range data (OBSTACLE_DISTANCE_3D, a range image or a depth camera's
        frame) switches the planner from apf-cc to apf-cc-3d for the rest of the run (said once); both are
        memoryless, so the path goes on from the next tick."""
        heard = [name for key, name in THREE_D_SOURCES if key in view.points]
        if not self.auto or self.name == BY_DATA[3] or not heard:
            return
        source = heard[0]
        self.name = self.spec["name"] = BY_DATA[3]
        self.planner = make_planner(self.name, self._preset or None, self._params or None)
        log.info("3-D range data heard (%s): planner %s", source, self.name)

    def intent_mps(self, state: VehicleState) -> FloatArray:
        """The velocity this vehicle means to fly: its last command's (what a fleet's peers are told)."""
        return self.guidance.intent_mps(state)

    def restart_path(self) -> None:
        """The next planned tick starts a new path from where the vehicle is then."""
        self.guidance.restart()
        self.meter.reset()

    def new_goal(self) -> None:
        self.guidance.new_goal()
        self.meter.reset()

    def after(self, flying: bool) -> None:
        """A tick that did not fly its plan (a failsafe, a hold, arrived): the path starts again, the escape
        holds its virtual obstacles."""
        if not flying:
            self.guidance.hold()
            self.meter.reset()

    # ---- what the vehicle is known to do -------------------------------------------------------------------
    def autopilot_limits(self, dialect: Dialect | None, params: dict[str, float]) -> None:
        """The response the autopilot's own parameters imply, once they are read (a change is logged)."""
        if dialect is None or dialect.limits is None:
            return
        if not self._said:
            self._said = True
            log.info("braking model: %s", self.guidance.response.describe())
        lim = dialect.limits.read(params)
        read = from_limits(dialect.name, lim.accel_mps2, lim.tilt_rad, lim.vel_gain_per_s, lim.pos_gain_per_s,
                           lim.jerk_mps3)
        if read != self.read:
            self.read = read
            self._respond()
        if lim.speed_mps is not None and self.guidance.cap_speed(lim.speed_mps):
            log.info("cruise speed capped at the autopilot's %.2f m/s", lim.speed_mps)

    def sent(self, t_s: float, cmd: Command, state: VehicleState) -> None:
        """A flying tick sent cmd: the meter hears it, and now and then the measured response is redone."""
        self.meter.add(t_s, cmd.vel_mps, state.vel_mps)
        if t_s - self._measure_t >= MEASURE_EVERY_S:
            self._measure_t = t_s
            measured = self.meter.measure()
            if measured is not None and measured != self.measured:
                self.measured = measured
                self._respond(t_s)

    def _respond(self, t_s: float | None = None) -> None:
        """Fly the most conservative response now known; a change is logged (at INFO, a measured one at most
        every LOG_BRAKING_EVERY_S: a measured value near a read one can take turns with it)."""
        before = self.guidance.response
        now = self.guidance.set_response(self.read, self.measured)
        if (now.latency_from, now.decel_from) != (before.latency_from, before.decel_from) or \
                abs(now.latency_s - before.latency_s) > 0.05 or abs(now.decel_mps2 - before.decel_mps2) > 0.1:
            loud = t_s is None or t_s - self._logged_t >= LOG_BRAKING_EVERY_S
            if loud and t_s is not None:
                self._logged_t = t_s
            log.log(logging.INFO if loud else logging.DEBUG, "braking model: %s", now.describe())

    # ---- one tick ------------------------------------------------------------------------------------------
    def _seen(self, view: VehicleView) -> Sight | None:
        """What the depth camera has seen, where the guard bounds unseen space (None: it does not)."""
        if not self.limit_unseen:
            return None
        return view.depth.seen if view.depth is not None else SeenView.nothing()

    def heading(self, t_s: float, yaw_rad: float, cmd: Command | None) -> float:
        """The heading (ENU, rad) to hold after a tick that flew cmd: turned toward the planner's direction
        when the heading looks where the vehicle goes (companion.guidance.look), else yaw_rad as it was."""
        if self.look is None or cmd is None or cmd.rates:
            return yaw_rad
        return self.look.yaw(t_s, yaw_rad, cmd.sp.dir)

    def fly(self, snap: Snapshot, view: VehicleView, goal_m: FloatArray, prev: Setpoint | None,
            quiet: bool) -> tuple[Planned | Reason, PlanInputs | None]:
        """Plan this tick: the command, or why there is none (quiet: a planner error already said)."""
        t, state = snap.t_s, snap.state
        self.three_d_heard(view)
        world = view.tracker.obstacles(t, float(state.pos_m[2]))
        peers = None
        if self.peers is not None:               # a fleet's vehicles: from their messages, not the scan
            world, plan, limit, steer = self.peers.split(world, state.pos_m, self.intent_mps(state), self.radius_m, t)
            if plan is not None and limit is not None and len(plan):
                peers = PeerView(plan, limit, steer)
        points = view.sensed_points(t, self.range_timeout_s) if self.rates else None
        snap_state = None
        if self.stateful is not None and t - self._snap_t >= SNAPSHOT_EVERY_S:   # a planner with memory
            snap_state, self._snap_t = self.stateful.snapshot(), t                 # logged: replay starts here
        esc = self.guidance.escape
        virtual = len(esc.centres) if esc is not None else 0
        seen = self._seen(view)
        out = self.guidance.step(t, state, world, goal_m, prev, points, peers, seen)
        if esc is not None and len(esc.centres) != virtual and len(esc.centres):
            log.info("no progress toward the goal for %.1f s: virtual obstacle %d placed", esc.cfg.stall_s,
                     len(esc.centres))
        inputs = PlanInputs(state, out.planned_obstacles, goal_m, prev, out.compute_us, snap_state)
        if isinstance(out, Failed):
            if out.error is not None and not quiet:
                log.error("planner %s failed", self.name, exc_info=out.error)
            return Reason(out.fault.value), inputs if out.fault.value == Reason.NON_FINITE.value else None
        return Planned(out.sp, out.pos_m, out.vel_mps, out.mode, out), inputs
