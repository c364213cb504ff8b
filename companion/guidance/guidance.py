"""Guidance: one tick's state, tracked obstacles and goal in, the command to send out.

    escape (virtual obstacles where progress stalled)
      -> planner (the direction, or a rate planner's body rates)
      -> cruise (how fast along it, anchored on the path)             [setpoint_mode "cruise"]
      -> clearance guard (stoppable short of every obstacle, given the vehicle's measured response, and,
         with a limited field of view, short of the edge of what was seen)
      -> the velocity sent corrected for a bias in the autopilot's velocity estimate (guidance/bias.py)

The service (`companion run`), the fast harness, the fleet harness and so every SITL flight and every
comparison fly this one object, so what is measured is what flies. It holds the planner's memory, the
cruise path, the escape's virtual obstacles and the commands in flight; `restart` and `new_goal` say when
those start again. A fleet's other vehicles come in as a `PeerView` (obstacles for the planner, for the
limits, and this vehicle's share of each avoidance). A planner that raises or gives non-finite output is a
`Fault`, never an exception out of the tick.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState, concat_obstacles
from companion.guidance.bias import VelocityBias
from companion.guidance.guard import ClearanceGuard
from companion.guidance.response import Response, conservative
from companion.perception.view import Sight
from companion.planning.base import Planner, PlannerInputError, RatePlanner, Shaped
from companion.planning.cruise import BRAKE_TILT_FRACTION, CRUISE, Cruise, CruiseConfig
from companion.planning.escape import Escape, EscapeConfig
from companion.vehicle.airframe import GRAVITY_MPS2, Airframe

Steer = Callable[[FloatArray], FloatArray]


class Fault(enum.Enum):
    """Why a tick has no command (the service holds; the values are its failsafe reasons)."""

    PLANNER_ERROR = "planner_error"
    NON_FINITE = "non_finite_output"


@dataclass(frozen=True, slots=True)
class PeerView:
    """A fleet's other vehicles this tick: as the planner sees them, as the speed limits see them, the steer
    that takes this vehicle's share of each avoidance (companion.planning.reciprocal), and those the
    clearance guard keeps clear of as it does obstacles (`guard`: the peers only sensed, not sharing; a
    sharing peer takes its half of each avoidance, which the guard, braking for the whole, would undo)."""

    plan: Obstacles
    limit: Obstacles
    steer: Steer | None = None
    guard: Obstacles | None = None


RATES = "rates"                 # Command.mode of a rate planner's tick: SET_ATTITUDE_TARGET with its body rates
GUARDED = "velocity"            # what the guard sends when it steps in: a velocity alone
HOLD = "position"               # at the goal: the goal, no feed-forward
HOLD_CORRECTED = "position+velocity"   # ... with a velocity estimate's bias corrected for (guidance/bias.py)
# which parts of (position target, velocity) each mode sends: what the autopilot flies, and the guard checks
_SENDS = {CRUISE: (True, True), "position+velocity": (True, True), "position": (True, False),
          "velocity": (False, True), RATES: (False, False)}


@dataclass(frozen=True, slots=True)
class Command:
    """One tick's command: pos_m / vel_mps (ENU) sent as `mode` says (a setpoint mode, or RATES: the planner's
    body rates, sp.rates_rad_s). guarded: the clearance guard replaced what the planner and cruise asked for;
    room_m: the guard's least predicted room beyond the margin; demanded_mps: the velocity the autopilot is
    expected to fly; planned_obstacles: what the planner was given; compute_us: planner + cruise + guard."""

    sp: Setpoint
    pos_m: FloatArray
    vel_mps: FloatArray
    mode: str
    guarded: bool
    room_m: float
    demanded_mps: FloatArray
    planned_obstacles: Obstacles
    compute_us: float

    @property
    def rates(self) -> bool:
        return self.mode == RATES

    @property
    def arrived(self) -> bool:
        return self.sp.arrived


@dataclass(frozen=True, slots=True)
class Failed:
    """A tick whose planner gave nothing usable: why, what it was given, and the exception where the planner
    raised one other than PlannerInputError (a planner bug: the service logs it, the harness raises it)."""

    fault: Fault
    planned_obstacles: Obstacles
    compute_us: float
    error: Exception | None = None


@dataclass(frozen=True, slots=True)
class GuidanceConfig:
    """What shapes guidance beyond the planner: how setpoints are formed (setpoint_mode), the cruise speed
    (<= 0: the airframe's), the cruise's physics (whose latency, deceleration and stop margin are the
    configured response), escape, the tick period a new path's first command assumes, and whether the
    clearance guard runs (only the thesis's reproduction flies without it)."""

    setpoint_mode: str = CRUISE
    cruise_speed_mps: float = 0.0
    cruise: CruiseConfig = field(default_factory=CruiseConfig)
    escape: EscapeConfig = field(default_factory=EscapeConfig)
    tick_s: float = 0.02
    guard: bool = True              # False: the thesis's method alone (companion reproduce), never the product


def configured_response(cruise: CruiseConfig) -> Response:
    """What the configuration itself says: [cruise] latency_s, and decel_mps2 where set (0: not configured, so
    it constrains nothing here)."""
    return Response(cruise.latency_s, cruise.decel_mps2 if cruise.decel_mps2 > 0 else math.inf, 0.0)


def airframe_response(af: Airframe, cruise: CruiseConfig) -> Response:
    """The airframe's response (half its tilt-limited deceleration, its position gain): what the simulated
    vehicle does, and the stand-in for a real one until that autopilot's own limits are read."""
    decel = BRAKE_TILT_FRACTION * GRAVITY_MPS2 * math.tan(af.max_tilt_rad)
    source = f"airframe {af.name}"
    return Response(cruise.latency_s, decel, af.pos_gain_per_s, source, source)


class Guidance:
    """The one guidance pipeline (see the module's docstring)."""

    def __init__(self, planner: Planner, af: Airframe, cfg: GuidanceConfig | None = None) -> None:
        self.cfg = c = cfg or GuidanceConfig()
        self.planner = planner
        self.rates = isinstance(planner, RatePlanner)
        if isinstance(planner, Shaped):
            planar, radius = planner.dims == 2, float(planner.robot_radius_m)
        else:
            planar, radius = not self.rates, af.collision_radius_m
        self.planar = planar
        self.radius_m = radius
        cruising = c.setpoint_mode == CRUISE and not self.rates
        self.configured = configured_response(c.cruise)
        self.airframe = airframe_response(af, c.cruise)
        self.response = conservative(self.configured, self.airframe)
        self.cruise = (Cruise(c.cruise, min(c.cruise_speed_mps if c.cruise_speed_mps > 0 else af.cruise_speed_mps,
                                            af.max_speed_mps), self.response.decel_mps2, radius, planar)
                       if cruising else None)
        esc = Escape(c.escape, radius, planar) if cruising else None
        self.escape = esc if esc is not None and esc.enabled else None
        self.guard = ClearanceGuard(radius, c.cruise.stop_margin_m, ground=not planar)
        self.bias = VelocityBias(c.cruise.bias_window_s, c.cruise.bias_deadband_mps, c.cruise.bias_max_mps)
        self._last_t: float | None = None

    # ---- what the vehicle is known to do -------------------------------------------------------------------
    def set_response(self, read: Response | None, measured: Response | None = None) -> Response:
        """Brake with the most conservative of the configured response, the one the autopilot's own limits imply
        (read; until then the airframe's stands in for it) and the one measured in flight; the cruise governor
        plans with its deceleration too. Returns the response now flown."""
        r = conservative(self.configured, read if read is not None else self.airframe, measured)
        self.response = r
        if self.cruise is not None:
            self.cruise.decel = r.decel_mps2
            self.cruise.accel = 2.0 * r.decel_mps2
            if r.latency_s != self.cruise.cfg.latency_s:
                self.cruise.cfg = replace(self.cruise.cfg, latency_s=r.latency_s)
        return r

    def cap_speed(self, speed_mps: float) -> bool:
        """Cruise no faster than the autopilot will fly (its own horizontal speed limit); True if that lowered it."""
        if self.cruise is None or not speed_mps < self.cruise.speed:
            return False
        self.cruise.speed = speed_mps
        return True

    # ---- the path's life ---------------------------------------------------------------------------------
    def restart(self) -> None:
        """The next tick starts a new path from where the vehicle is then (engagement, after a hold)."""
        self._last_t = None
        if self.cruise is not None:
            self.cruise.reset()
        self.guard.reset()

    def new_goal(self) -> None:
        self.restart()
        if self.escape is not None:
            self.escape.reset()

    def hold(self) -> None:
        """A tick that did not fly guidance's command (a failsafe, a hold, arrived): the path starts again, the
        escape does not count the time as a stall."""
        self.restart()
        if self.escape is not None:
            self.escape.hold()

    def intent_mps(self, state: VehicleState) -> FloatArray:
        """The velocity this vehicle means to fly: its last command's (what a fleet's peers are told)."""
        vel = self.cruise.vel if self.cruise is not None else None
        out: FloatArray = state.vel_mps.copy() if vel is None else vel.copy()
        return out

    # ---- one tick ----------------------------------------------------------------------------------------
    def step(self, t_s: float, state: VehicleState, world: Obstacles, goal_m: FloatArray, prev: Setpoint | None,
             points_m: FloatArray | None = None, peers: PeerView | None = None,
             view: Sight | None = None) -> Command | Failed:
        """This tick's command from the vehicle's state, the tracked obstacles (`world`), the goal and the
        planner's previous setpoint. points_m (K, 3): the sensed points a rate planner's DVZ is cast on (None:
        it is cast on the obstacles, as a harness's perfect knowledge has them). view: what a limited field of
        view has seen, for the guard (None: the sensors see all around)."""
        self.bias.update(t_s, state)
        limits = guarded = world
        planned = world
        if self.escape is not None:              # a stall behind a fleet's peer is a wait: the world alone
            self.escape.update(t_s, state.pos_m, goal_m, world)
            planned = self.escape.augment(world, float(goal_m[2]))
        steer = None
        if peers is not None and len(peers.plan):
            planned = concat_obstacles([planned, peers.plan])
            limits = concat_obstacles([limits, peers.limit])
            steer = peers.steer
        if peers is not None and peers.guard is not None and len(peers.guard):
            guarded = concat_obstacles([world, peers.guard])
        if self.rates and points_m is not None:   # the service's sensed points; a harness's rate planner sees
            planned = replace(planned, points_m=points_m)   # the obstacles themselves (perfect knowledge)
        c0 = time.perf_counter_ns()
        try:
            sp = self.planner.plan(state, planned, goal_m, prev)
        except Exception as exc:                 # bad input (PlannerInputError) or a planner bug: never out of the tick
            self.restart()
            bug = None if isinstance(exc, PlannerInputError) else exc
            return Failed(Fault.PLANNER_ERROR, planned, (time.perf_counter_ns() - c0) / 1000.0, bug)
        if not (np.isfinite(sp.pos_m).all() and np.isfinite(sp.vel_mps).all()):
            self.restart()
            return Failed(Fault.NON_FINITE, planned, (time.perf_counter_ns() - c0) / 1000.0)
        dt = self.cfg.tick_s if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        if sp.arrived:                           # at the goal: hold it, no feed-forward (guarded as any command)
            self.restart()
            mode, pos, vel = HOLD, np.array(goal_m, dtype=np.float64), np.zeros(3)
        elif self.cruise is not None:
            mode = self.cfg.setpoint_mode
            cmd = self.cruise.command(state, limits, goal_m, sp, dt, steer, planned)
            pos, vel = cmd.pos_m, cmd.vel_mps
        else:
            mode = RATES if self.rates and sp.rates_rad_s is not None else self.cfg.setpoint_mode
            pos, vel = sp.pos_m, sp.vel_mps
        if not self.cfg.guard:
            return Command(sp, pos, vel, mode, False, math.inf, vel, planned, (time.perf_counter_ns() - c0) / 1000.0)
        # the guard judges the motion meant (what the vehicle flies once the bias is corrected for)
        send_pos, send_vel = _SENDS[mode]
        g = self.guard.check(t_s, state, guarded, pos if send_pos else None, vel if send_vel else None,
                             self.response, self.cfg.tick_s, view)
        if g.cut:
            assert g.vel_mps is not None
            if self.cruise is not None:
                # the path goes on from the velocity the guard allowed, at most the cruise speed (the guard's
                # velocity carries the position loop's pull too), and from here: a pull that the guard had to
                # cut would only be asked for again
                v = g.vel_mps
                speed = float(np.sqrt(v @ v))
                self.cruise.vel = v * (self.cruise.speed / speed) if speed > self.cruise.speed else v.copy()
                self.cruise.anchor = None
                self.cruise.sent_instead(v)
            pos, vel, mode = state.pos_m.copy(), g.vel_mps, GUARDED    # (pos_m: where it was, for the record)
        corr = self.bias.correction() if _SENDS[mode][1] or sp.arrived else None
        if corr is not None:                     # (the hold too: it is flown on the same biased estimate)
            vel = vel + corr
            if sp.arrived:
                mode = HOLD_CORRECTED
        return Command(sp, pos, vel, mode, g.cut, g.room_m, g.demanded_mps, planned,
                       (time.perf_counter_ns() - c0) / 1000.0)
