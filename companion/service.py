"""The companion service: snapshot -> perceive -> plan -> send, every tick, with failsafes.

`Service.create` opens the link (no I/O in __init__); `run` keeps heartbeat, tick and engagement
tasks in one TaskGroup and shuts down cleanly on cancellation. The tick runs on a timer at
`rate_hz`, or in lockstep (SITL) on every state message, stamping setpoints with that state's
time_boot_ms so the bridge stays deterministic. Each failsafe has a reason, a STATUSTEXT (on
change) and a log line.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig
from companion.core import frames
from companion.core.state import Setpoint
from companion.flightlog import FlightLog, hold_record, tick_record
from companion.journal import AutopilotWait
from companion.mavlink.dialect import ATT_IGNORE
from companion.mavlink.link import Link, MavlinkLink
from companion.mavlink.streams import StreamRequests
from companion.perception.tracker import Tracker
from companion.planning import PlannerInputError, make_planner
from companion.planning.cruise import cruise_for, escape_for
from companion.sdnotify import Notifier
from companion.vehicle.airframe import load_airframe
from companion.vehicle_view import VehicleView

log = logging.getLogger("companion")
SNAPSHOT_EVERY_S = 1.0      # a planner with memory logs its state this often: a rotated log replays from there
COMPUTE_SAMPLES = 4096      # planner timings kept (the latest): bounded whatever the uptime
STOP_HOLD_WAIT_S = 1.0      # on a clean stop, how long to wait for the autopilot to take its hold mode


class Reason(Enum):
    OK = "ok"
    NO_GOAL = "no_goal"
    NOT_ENGAGED = "not_engaged"
    STATE_STALE = "state_stale"
    RANGE_STALE = "range_stale"
    PLANNER_ERROR = "planner_error"
    NON_FINITE = "non_finite_output"
    LINK_LOST = "link_lost"
    ARRIVED = "arrived"


class Phase(Enum):
    """Auto-engagement (SITL, bench): what the service itself does to get into offboard."""

    WAIT = "wait"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    STREAM = "stream"
    SWITCH = "switch"
    ENGAGED = "engaged"
    RELEASED = "released"        # the pilot took another mode: we stop commanding


@dataclass
class Stats:
    ticks: int = 0
    sent: int = 0
    failsafes: dict[str, int] = field(default_factory=dict)
    compute_us: deque[float] = field(default_factory=lambda: deque(maxlen=COMPUTE_SAMPLES))


class Service:
    def __init__(self, cfg: ServiceConfig, link: Link) -> None:
        self.cfg = cfg
        self.link = link
        self._t0 = time.monotonic()
        self.view = VehicleView(cfg.mavlink.autopilot_system, cfg.mavlink.autopilot_component,
                                Tracker(cfg.perception), self.now, sensor_sources=cfg.mavlink.range_sources(),
                                outage_s=cfg.failsafe.link_timeout_s)
        p = cfg.planner
        self.planner_spec = {"name": p.name, "preset": p.preset, "params": dict(p.params), "model": p.model,
                             "grid": p.grid}
        self.planner = make_planner(p.name, p.preset or None, dict(p.params) or None, p.model or None,
                                    p.grid or None)
        self.rates = getattr(self.planner, "command", "setpoint") == "rates"   # GNN: SET_ATTITUDE_TARGET
        # cruise (the default): the planner's direction at a speed that can stop short of what it sees
        af = load_airframe(cfg.airframe)
        cruising = p.setpoint_mode == "cruise"
        self.cruise = cruise_for(self.planner, af, cfg.cruise_speed_mps, cfg.cruise) if cruising else None
        self.escape = escape_for(self.planner, af, cfg.escape) if cruising else None
        self._cruise_t: float | None = None
        self.arrived_hold = False                 # at the goal: hold it until pushed beyond goal_release_m
        self.goal = None if cfg.goal_m is None else np.array(cfg.goal_m)
        self.prev: Setpoint | None = None
        self.reason = Reason.NOT_ENGAGED
        self.phase = Phase.WAIT
        self.phase_t = 0.0
        self.stream_t: float | None = None
        self.hold_m: np.ndarray | None = None
        self.yaw_hold: float | None = None        # ENU heading latched when commanding starts
        self.arrived_said = False
        self.stats = Stats()
        self.flightlog = FlightLog(cfg.log.path, cfg.log.max_bytes, cfg.log.backups)
        self.notifier = Notifier()
        m = cfg.mavlink
        self.autopilot_wait = AutopilotWait(m.autopilot_system, m.autopilot_component, m.url, self.notifier)
        self.telemetry: Any = None
        self._last_cmd_t = -math.inf
        self._last_tick_wall = -math.inf
        self._last_state_tick_ms = -(10 ** 9)
        self._idle_logged_t = -math.inf
        self._snap_t = -math.inf
        self._after_send: Any = None

    @classmethod
    async def create(cls, cfg: ServiceConfig, link: Link | None = None) -> Service:
        cfg.validate()
        # the link's threads hand messages to the loop: with CPython's default 5 ms GIL switch interval
        # a state message can wait that long for the tick; 0.5 ms keeps state-in -> setpoint-out short
        sys.setswitchinterval(0.0005)
        if link is None:
            m = cfg.mavlink
            link = await asyncio.to_thread(MavlinkLink.from_config, m, cfg.failsafe.link_timeout_s)
        svc = cls(cfg, link)
        # tick inside each state message's handling: a setpoint leaves as soon as the state that asks for
        # it arrives, and the tick sees exactly the messages before it in the stream (SITL repeats)
        svc.view.on_state = svc._on_state
        link.start(svc.view.handle)
        if cfg.telemetry.enabled:
            from companion.telemetry.zenoh_link import ZenohTelemetry

            loop = asyncio.get_running_loop()
            svc.telemetry = await asyncio.to_thread(ZenohTelemetry, cfg.telemetry, cfg.vehicle, loop, svc.set_goal,
                                                    svc.view.range_image, svc._bad_input)
        svc.notifier.ready()
        return svc

    def set_goal(self, goal_m: np.ndarray) -> None:
        """A new goal (config, CLI or Zenoh): replan from here."""
        self.goal = np.asarray(goal_m, dtype=np.float64)
        self.prev = None
        self.arrived_said = False
        self.arrived_hold = False
        self._restart_path()
        if self.escape is not None:
            self.escape.reset()
        log.info("goal set to %s", self.goal.tolist())

    def _bad_input(self, why: str) -> None:
        self.view.dropped["zenoh"] += 1
        log.warning("dropped Zenoh input: %s", why)

    def _on_state(self) -> None:
        """A state message: tick now (lockstep: every one; otherwise at most at rate_hz by the autopilot's
        own time_boot_ms, so a fast state stream never drives setpoints faster than configured)."""
        ms = self.view.state_ms
        if self.cfg.lockstep or not 0 <= ms - self._last_state_tick_ms < 900.0 / self.cfg.rate_hz:
            self._last_state_tick_ms = ms
            self.tick()

    def now(self) -> float:
        """Seconds on the service's clock: the vehicle's time_boot_ms in lockstep, else monotonic."""
        if self.cfg.lockstep:
            return self.view.sim_ms / 1000.0
        return time.monotonic() - self._t0

    # ---- sending --------------------------------------------------------------------------------
    def _command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        m = self.cfg.mavlink
        self.link.send(self.link.mav.command_long_encode(m.autopilot_system, m.autopilot_component, cmd, 0, *p))

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    def send_setpoint(self, pos_m: np.ndarray, vel_mps: np.ndarray, mode: str) -> None:
        d = self.view.dialect
        if d is None:
            return
        mask = {"position": d.mask_pos, "velocity": d.mask_vel, "position+velocity": d.mask_posvel,
                "cruise": d.mask_posvel}[mode]
        p = frames.enu_to_ned(pos_m - np.zeros(3)).tolist()
        v = frames.enu_to_ned(vel_mps).tolist()
        m = self.cfg.mavlink
        # the heading held since engagement (both dialects follow the yaw field: see mavlink/dialect.py)
        yaw_ned = frames.yaw_enu_to_ned(self.yaw_hold if self.yaw_hold is not None else self.view.yaw_rad)
        msg = self.link.mav.set_position_target_local_ned_encode(
            self.view.state_ms, m.autopilot_system, m.autopilot_component, M.MAV_FRAME_LOCAL_NED, mask,
            *p, *v, 0.0, 0.0, 0.0, yaw_ned, 0.0)
        self.link.send(msg)
        self.stats.sent += 1

    def send_rates(self, sp: Setpoint) -> None:
        """SET_ATTITUDE_TARGET: body rates (FRD) and the thrust field in the dialect's meaning: on ArduCopter
        (unless its GUID_OPTIONS says thrust) the climb-rate demand for sp.climb_mps, 0.5 holding altitude;
        elsewhere the normalised collective from the vertical-speed loop the GNN was trained with."""
        v = self.view
        d = v.dialect
        if d is None or sp.rates_rad_s is None:
            return
        if d.climb_thrust is not None and d.climb_thrust.applies(v.params):
            thrust = d.climb_thrust.thrust(sp.climb_mps, v.params)
        else:
            roll, pitch, _ = frames.quat_to_euler(v.quat)
            thrust = self.planner.thrust_fraction(sp.climb_mps, float(v.vel_mps[2]), roll, pitch)  # type: ignore[attr-defined]
        p, q, r = frames.flu_to_frd(sp.rates_rad_s).tolist()
        m = self.cfg.mavlink
        msg = self.link.mav.set_attitude_target_encode(
            v.state_ms, m.autopilot_system, m.autopilot_component, ATT_IGNORE, [1.0, 0.0, 0.0, 0.0], p, q, r, thrust)
        self.link.send(msg)
        self.stats.sent += 1

    # ---- the tick ---------------------------------------------------------------------------------
    def tick(self) -> None:
        """One tick; nothing raised in it ends the service: an unexpected error is a planner failsafe."""
        try:
            self._tick()
        except Exception:
            log.exception("tick failed; holding")
            self._after_send = None
            t = self.now()
            self._set_reason(Reason.PLANNER_ERROR, t)
            v = self.view
            if v.dialect is not None and (v.offboard or self.cfg.lockstep):
                with contextlib.suppress(Exception):
                    self.hold_m = self.hold_m if self.hold_m is not None else v.pos_m.copy()
                    self.send_setpoint(self.hold_m, np.zeros(3), "position")

    def _tick(self) -> None:
        t = self.now()
        v = self.view
        self.stats.ticks += 1
        self._last_tick_wall = time.monotonic()
        self.notifier.watchdog()             # systemd restarts us if the tick loop ever stalls
        if v.dialect is None:
            return
        if t - v.autopilot_t > self.cfg.failsafe.link_timeout_s and not self.cfg.lockstep:
            self._set_reason(Reason.LINK_LOST, t)   # the autopilot's own offboard-loss failsafe takes over
            self._restart_path()
            return
        if self.cfg.engage.auto:
            self._engage(t)
        # auto-engage commands only once its own sequence is through (ArduCopter is in GUIDED from before
        # arming: setpoints during its takeoff would cut the climb short)
        commanding = v.offboard and self.phase is not Phase.RELEASED and (
            not self.cfg.engage.auto or self.phase is Phase.ENGAGED)
        streaming = self.cfg.engage.auto and self.phase in (Phase.STREAM, Phase.SWITCH)
        if not (commanding or streaming or self.cfg.lockstep):
            self.hold_m = self.yaw_hold = None      # a later engagement starts from where the vehicle is then
            self._set_reason(Reason.NOT_ENGAGED, t)
            sent = v.dialect.name == "px4" and t - v.state_t <= self.cfg.failsafe.state_timeout_s   # fresh state only
            if sent:
                # PX4 takes OFFBOARD only while setpoints already stream: offer "hold here" until the pilot
                # switches (it is ignored in every other mode)
                self.send_setpoint(v.pos_m.copy(), np.zeros(3), "position")
            if t - self._idle_logged_t >= 1.0:    # waiting on the ground for hours must not rotate flights away
                self._idle_logged_t = t
                state, pos = v.state(), v.pos_m.copy()
                self.flightlog.write(lambda: hold_record(t, Reason.NOT_ENGAGED.value, state, pos, np.zeros(3),
                                                         "position" if sent else None))
            return
        if self.yaw_hold is None:
            self.yaw_hold = v.yaw_rad
        pos, vel, reason = self._decide(t, commanding)
        self._set_reason(reason, t)
        mode: str | None = None
        sp = self.prev
        if reason is Reason.OK and self.rates and sp is not None and sp.rates_rad_s is not None \
                and not sp.arrived:                # arrived: a position setpoint at the goal instead
            self.send_rates(sp)
            mode = "rates"
        else:
            mode = (self.cfg.planner.setpoint_mode if reason is Reason.OK
                    else "velocity" if reason is Reason.RANGE_STALE and self.cfg.failsafe.range_speed_cap_mps > 0
                    and self._after_send is not None else "position")
            self.send_setpoint(pos, vel, mode)
        if self._after_send is not None:      # logging and telemetry only once the setpoint is on its way
            self._after_send()
            self._after_send = None
        elif reason is not Reason.OK:
            state = v.state()
            self.flightlog.write(lambda: hold_record(t, reason.value, state, pos, vel, mode))

    def _record(self, t: float, state: Any, obstacles: Any, goal: Any, prev: Setpoint | None, sp: Setpoint,
                us: float, snap: dict[str, Any] | None = None) -> None:
        self.flightlog.write(lambda: tick_record(t, self.planner_spec, state, obstacles, goal, prev, sp, "ok", us,
                                                 snap))
        if self.telemetry is not None:
            self.telemetry.tick(t, state, obstacles, sp, "ok")

    def _restart_path(self) -> None:
        """The next planned tick starts a new cruise path from where the vehicle is then."""
        self._cruise_t = None
        if self.cruise is not None:
            self.cruise.reset()

    def _decide(self, t: float, commanding: bool) -> tuple[np.ndarray, np.ndarray, Reason]:
        pos, vel, reason = self._decide_planned(t, commanding)
        if reason not in (Reason.OK, Reason.RANGE_STALE):     # stale range with a speed cap still flies
            self._restart_path()
            if self.escape is not None:
                self.escape.hold()
        return pos, vel, reason

    def _decide_planned(self, t: float, commanding: bool) -> tuple[np.ndarray, np.ndarray, Reason]:
        v = self.view
        f = self.cfg.failsafe
        hold = self.hold_m if self.hold_m is not None else v.pos_m.copy()
        if not commanding:                    # streaming before the switch: "hold here", nothing latched
            self.hold_m = self.yaw_hold = None
            return v.pos_m.copy(), np.zeros(3), Reason.NOT_ENGAGED
        if t - v.state_t > f.state_timeout_s:
            self.hold_m = hold
            return hold, np.zeros(3), Reason.STATE_STALE
        if self.goal is None:
            self.hold_m = hold                # latched: holding means staying put, not following the drift
            return hold, np.zeros(3), Reason.NO_GOAL
        if self.arrived_hold:                 # hold the goal itself until pushed well away from it
            if float(np.linalg.norm(v.pos_m - self.goal)) <= self.cfg.goal_release_m:
                return self.goal.copy(), np.zeros(3), Reason.ARRIVED
            self.arrived_hold = self.arrived_said = False
            self.prev = None
            log.info("pushed %.2f m from the goal: flying back", float(np.linalg.norm(v.pos_m - self.goal)))
        range_stale = t - v.range_t > f.range_timeout_s
        if range_stale and f.range_speed_cap_mps <= 0:
            self.hold_m = hold
            return hold, np.zeros(3), Reason.RANGE_STALE
        state = v.state()
        sensed = obstacles = v.tracker.obstacles(t, float(v.pos_m[2]))
        if self.escape is not None:              # virtual obstacles where progress stalled (local minima)
            if self.escape.update(t, v.pos_m, self.goal, sensed):
                log.info("no progress toward the goal for %.1f s: virtual obstacle %d placed",
                         self.escape.cfg.stall_s, len(self.escape.centres))
            obstacles = self.escape.augment(sensed, float(self.goal[2]))
        if self.rates:                        # the GNN's DVZ is cast on the sensed points themselves
            obstacles = dataclasses.replace(obstacles, points_m=v.sensed_points(t, f.range_timeout_s))
        snap = None
        snapshot = getattr(self.planner, "snapshot", None)     # a planner with memory (the GNN's images)
        if snapshot is not None and t - self._snap_t >= SNAPSHOT_EVERY_S:
            snap, self._snap_t = snapshot(), t                 # logged, so replay can start here
        c0 = time.perf_counter_ns()
        try:
            sp = self.planner.plan(state, obstacles, self.goal, self.prev)
        except Exception as exc:              # bad input (PlannerInputError) or a planner bug: hold, never crash
            if not isinstance(exc, PlannerInputError) and self.reason is not Reason.PLANNER_ERROR:
                log.exception("planner %s failed", self.cfg.planner.name)
            self.hold_m = hold
            return hold, np.zeros(3), Reason.PLANNER_ERROR
        us = (time.perf_counter_ns() - c0) / 1000.0
        self.stats.compute_us.append(us)
        if not (np.all(np.isfinite(sp.pos_m)) and np.all(np.isfinite(sp.vel_mps))):
            self.hold_m = hold
            return hold, np.zeros(3), Reason.NON_FINITE
        goal, prev = self.goal, self.prev
        self._after_send = lambda: self._record(t, state, obstacles, goal, prev, sp, us, snap)
        self.prev = sp
        self.hold_m = None
        pos, vel = sp.pos_m, sp.vel_mps
        if self.cruise is not None and not sp.arrived:
            dt = 1.0 / self.cfg.rate_hz if self._cruise_t is None else t - self._cruise_t   # a new path: one tick
            self._cruise_t = t
            c = self.cruise.command(state, sensed, self.goal, sp, dt)
            pos, vel = c.pos_m, c.vel_mps
        if range_stale:          # configured to cap speed rather than hold
            speed = float(np.linalg.norm(vel))
            if speed > f.range_speed_cap_mps:
                vel = vel * (f.range_speed_cap_mps / speed)
            return pos, vel, Reason.RANGE_STALE
        if sp.arrived and float(np.linalg.norm(v.pos_m - self.goal)) <= self.cfg.goal_tolerance_m:
            self.arrived_hold = True
            if not self.arrived_said:
                self.arrived_said = True
                self.statustext("companion: arrived at goal")
                log.info("arrived at goal %s", self.goal.tolist())
                if self.telemetry is not None:
                    self.telemetry.status("arrived")
            return self.goal.copy(), np.zeros(3), Reason.ARRIVED
        return pos, vel, Reason.OK

    def _set_reason(self, reason: Reason, t: float) -> None:
        if reason is self.reason:
            return
        failsafe = reason in (Reason.STATE_STALE, Reason.RANGE_STALE, Reason.PLANNER_ERROR, Reason.NON_FINITE,
                              Reason.LINK_LOST)
        if failsafe:
            self.stats.failsafes[reason.value] = self.stats.failsafes.get(reason.value, 0) + 1
            self.statustext(f"companion failsafe: {reason.value}", M.MAV_SEVERITY_WARNING)
            log.warning("failsafe %s at t=%.3f", reason.value, t)
            if self.telemetry is not None:
                self.telemetry.status(f"failsafe: {reason.value}")
        elif self.reason is not Reason.NOT_ENGAGED or reason is not Reason.NOT_ENGAGED:
            log.info("state %s -> %s at t=%.3f", self.reason.value, reason.value, t)
        self.notifier.status(reason.value)
        self.reason = reason

    # ---- engagement --------------------------------------------------------------------------------
    def _engage(self, t: float) -> None:
        v = self.view
        due = t - self._last_cmd_t >= 1.0
        step = _PHASES[self.phase]
        nxt = step(self, t, due)
        if nxt is not self.phase:
            log.info("engage %s -> %s at t=%.2f", self.phase.value, nxt.value, t)
            self.phase, self.phase_t = nxt, t
        if self.phase is Phase.ENGAGED and not v.offboard:
            self.phase = Phase.RELEASED
            self.statustext("companion: pilot took control, standing by")

    def _cmd_once(self, t: float, cmd: int, *params: float) -> None:
        self._command(cmd, *params)
        self._last_cmd_t = t

    # ---- tasks -------------------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None) -> None:
        stop = stop or asyncio.Event()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeats(stop))
                tg.create_task(self._ticks(stop))
                tg.create_task(self._request_streams(stop))
                tg.create_task(self._watch_autopilot(stop))
                await stop.wait()
                raise _Stop
        except* _Stop:
            await self._hand_back()
        finally:
            self.close()

    async def _hand_back(self) -> None:
        """A clean stop (SIGTERM, systemctl stop) while commanding: ask the autopilot for its hold mode (PX4
        AUTO.LOITER, ArduCopter BRAKE) and keep a hold setpoint streaming until it reports that mode, for at
        most STOP_HOLD_WAIT_S; then go quiet. Without this PX4 takes the silence for offboard loss (RTL by
        default). On a crash the autopilot's own failsafe remains the net."""
        v, d = self.view, self.view.dialect
        if d is None or not v.offboard or self.phase is Phase.RELEASED or self.cfg.lockstep:
            return                                    # (lockstep SITL stops with its bridge)
        name = d.custom_mode_name(d.hold_mode)
        log.info("stopping: asking the autopilot to hold (%s)", name)
        hold = self.hold_m if self.hold_m is not None else v.pos_m.copy()
        deadline = time.monotonic() + STOP_HOLD_WAIT_S
        while time.monotonic() < deadline:
            with contextlib.suppress(Exception):
                self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              *mode_params(d.name, d.hold_mode))
                self.send_setpoint(hold, np.zeros(3), "position")
            await asyncio.sleep(0.1)
            if v.custom_mode == d.hold_mode:
                log.info("the autopilot holds in %s", name)
                self.statustext(f"companion: stopped, vehicle in {name}")
                return
        log.warning("the autopilot did not take %s within %.1f s; its own offboard-loss action follows",
                    name, STOP_HOLD_WAIT_S)

    async def _heartbeats(self, stop: asyncio.Event) -> None:
        period = 1.0 / self.cfg.mavlink.heartbeat_hz
        while not stop.is_set():
            self.link.send(self.link.mav.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0,
                                                          0, M.MAV_STATE_ACTIVE))
            await asyncio.sleep(period)

    async def _watch_autopilot(self, stop: asyncio.Event) -> None:
        """Say (log and systemd STATUS) every few seconds while the autopilot is not heard, once when it is."""
        while not stop.is_set():
            v, d = self.view, self.view.dialect
            quiet_s = self.now() - v.autopilot_t
            fresh = d is not None and (self.cfg.lockstep or quiet_s <= self.cfg.failsafe.link_timeout_s)
            self.autopilot_wait.poll(fresh, d.name if d is not None else "")
            await asyncio.sleep(1.0)

    async def _request_streams(self, stop: asyncio.Event) -> None:
        """Ask for the dialect's streams and parameters, never again for one refused, and report the input
        dropped (companion.mavlink.streams)."""
        await StreamRequests(self.view, self.link, self.cfg.mavlink, self.now).run(stop)

    async def _ticks(self, stop: asyncio.Event) -> None:
        """Ticks run on each state message (see create); this timer ticks only when the state stream is
        quiet for 1.5 periods, so the stale-state failsafe and the link check still run on time."""
        period = 1.0 / self.cfg.rate_hz
        if self.cfg.lockstep:       # the vehicle's clock stops with its messages: nothing to time out
            await stop.wait()
            return
        while not stop.is_set():
            await asyncio.sleep(period / 2)
            if time.monotonic() - self._last_tick_wall >= 1.5 * period:
                self.tick()

    def close(self) -> None:
        self.link.close()
        self.flightlog.close()
        self.notifier.close()
        if self.telemetry is not None:
            self.telemetry.close()


class _Stop(Exception):
    pass


def mode_params(dialect: str, custom_mode: int) -> tuple[int, ...]:
    """DO_SET_MODE params 2.. for a custom mode: PX4 takes its main and sub mode, ArduPilot the number."""
    if dialect == "px4":
        return ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
    return (custom_mode,)


# Auto-engagement phases. Climb: the takeoff is done when the height above home (HOME_POSITION, else where
# the vehicle armed) is within _climb_tolerance_m of engage.takeoff_alt_m, or when after engage.climb_timeout_s
# the climb has stopped above half of it (an autopilot that levels off short of the asked altitude).
# Link outages (no autopilot frame for failsafe.link_timeout_s; the tick sends nothing meanwhile):
# - the autopilot comes back still in OFFBOARD/GUIDED: commanding goes on (ArduCopter stays in GUIDED);
# - it comes back in another mode, first seen within OUTAGE_MODE_S of its return: that is its own
#   offboard-loss failsafe (PX4), not a pilot, so auto-engage takes offboard back the way it took it first
#   (stream, then ask for the mode);
# - a mode change while the link is up is the pilot's: stand by (RELEASED) until OFFBOARD/GUIDED is
#   selected again, by the pilot or a ground station, then command again (on PX4 the service's "hold here"
#   stream keeps OFFBOARD selectable meanwhile).
CLIMB_STOPPED_MPS = 0.1
OUTAGE_MODE_S = 3.0


def _climb_tolerance_m(alt_m: float) -> float:
    """How far below the asked altitude a takeoff counts as done: PX4 and ArduCopter end their takeoffs a
    little short and settle there."""
    return max(0.2, 0.1 * alt_m)


def _above_home_m(s: Service) -> float:
    return float(s.view.pos_m[2]) - s.view.home_z_m()


def _phase_wait(s: Service, t: float, due: bool) -> Phase:
    v = s.view
    if v.offboard:
        return Phase.ENGAGED
    if math.isfinite(v.state_t) and v.dialect is not None:
        alt = s.cfg.engage.takeoff_alt_m
        return Phase.ARM if not v.armed else Phase.STREAM if _above_home_m(s) >= alt - _climb_tolerance_m(alt) \
            else Phase.TAKEOFF
    return Phase.WAIT


def _phase_arm(s: Service, t: float, due: bool) -> Phase:
    v = s.view
    if v.armed:
        return Phase.TAKEOFF
    if due and v.dialect is not None:
        if v.dialect.name == "px4":          # PX4 climbs to MIS_TAKEOFF_ALT on NAV_TAKEOFF
            s.link.send(s.link.mav.param_set_encode(s.cfg.mavlink.autopilot_system,
                                                    s.cfg.mavlink.autopilot_component, b"MIS_TAKEOFF_ALT",
                                                    s.cfg.engage.takeoff_alt_m, M.MAV_PARAM_TYPE_REAL32))
        elif not v.offboard:                 # ArduCopter arms for a guided takeoff only in GUIDED
            s._cmd_once(t, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        *mode_params(v.dialect.name, v.dialect.offboard_mode))
            return Phase.ARM
        s._cmd_once(t, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    return Phase.ARM


def _phase_takeoff(s: Service, t: float, due: bool) -> Phase:
    if due:
        d = s.view.dialect
        # PX4: NaN altitude = its MIS_TAKEOFF_ALT; ArduCopter: param 7 is the altitude above home
        if d is not None and d.name == "ardupilot":
            s._cmd_once(t, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, s.cfg.engage.takeoff_alt_m)
        else:
            s._cmd_once(t, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    return Phase.CLIMB if s.view.acks.get(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED else Phase.TAKEOFF


def _phase_climb(s: Service, t: float, due: bool) -> Phase:
    v = s.view
    if not v.armed:
        return Phase.ARM
    alt, above = s.cfg.engage.takeoff_alt_m, _above_home_m(s)
    if above >= alt - _climb_tolerance_m(alt):
        return Phase.STREAM
    if t - s.phase_t >= s.cfg.engage.climb_timeout_s and above >= 0.5 * alt \
            and abs(float(v.vel_mps[2])) < CLIMB_STOPPED_MPS:
        log.info("the climb stopped %.2f m above home (asked for %.2f m): going on from there", above, alt)
        return Phase.STREAM
    return Phase.CLIMB


def _phase_stream(s: Service, t: float, due: bool) -> Phase:
    d = s.view.dialect
    need = d.min_stream_s if d is not None else 1.2
    return Phase.SWITCH if t - s.phase_t >= need else Phase.STREAM


def _phase_switch(s: Service, t: float, due: bool) -> Phase:
    v = s.view
    if v.offboard:
        return Phase.ENGAGED
    if due and v.dialect is not None:
        s._cmd_once(t, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    *mode_params(v.dialect.name, v.dialect.offboard_mode))
    return Phase.SWITCH


def _phase_engaged(s: Service, t: float, due: bool) -> Phase:
    v = s.view
    if v.offboard:
        return Phase.ENGAGED
    if s.phase_t <= v.resumed_t and t - v.resumed_t <= OUTAGE_MODE_S:
        s.statustext("companion: link back in failsafe, retaking", M.MAV_SEVERITY_WARNING)
        log.warning("the autopilot came back from a link outage in %s: taking offboard back",
                    v.dialect.custom_mode_name(v.custom_mode) if v.dialect is not None else v.custom_mode)
        return Phase.STREAM
    s.statustext("companion: pilot took control, standing by")
    return Phase.RELEASED


def _phase_released(s: Service, t: float, due: bool) -> Phase:
    if s.view.offboard:
        s.statustext("companion: offboard selected again, commanding")
        return Phase.ENGAGED
    return Phase.RELEASED


_PHASES = {Phase.WAIT: _phase_wait, Phase.ARM: _phase_arm, Phase.TAKEOFF: _phase_takeoff, Phase.CLIMB: _phase_climb,
           Phase.STREAM: _phase_stream, Phase.SWITCH: _phase_switch, Phase.ENGAGED: _phase_engaged,
           Phase.RELEASED: _phase_released}
