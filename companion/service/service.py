"""The companion service: fusion -> checks -> guidance -> decision -> commands, every tick, with failsafes.

`Service.create` opens the link (no I/O in __init__); `run` keeps heartbeat, tick, stream-request and
autopilot-watch tasks in one TaskGroup and shuts down cleanly on cancellation. Each message the link delivers
is stored by fusion (`receive`); the tick runs on each state message once it is stored: on those at least
0.9 of a `rate_hz` period after the last ticked (the autopilot's time_boot_ms), or in lockstep (SITL) on
every one, stamping setpoints with that state's time_boot_ms so the bridge stays deterministic; a timer
ticks only when the state stream has been quiet for 1.5 periods, so the stale-state failsafe still runs.
The Service only wires and keeps the clock: fusion (the vehicle view), decision (the failsafe policy),
pilot (planner, cruise, escape), commander (MAVLink per dialect), engager (auto-engagement), outcome (the
tick's records from what it sent) and recorder (flight log, counters, telemetry) do the work; in a fleet
([fleet] enabled) peers keeps the other vehicles' shared states and every tick shares this one's. Each
failsafe has a reason, a STATUSTEXT (on change) and a log line.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig
from companion.core.spin import SpinSelector
from companion.core.state import FloatArray, Setpoint
from companion.core.wire import PeerState
from companion.guidance.guidance import RATES
from companion.mavlink.link import RANGE_TYPES, Link, MavlinkLink
from companion.mavlink.streams import StreamRequests
from companion.perception.tracker import Tracker
from companion.planning.base import Planner
from companion.service import tasks
from companion.service.announce import Announcer
from companion.service.commander import Commander, thrust_field
from companion.service.decision import FLYING, POSITION, VELOCITY, Decision, Memory, Policy, Reason, check, decide
from companion.service.depth import DepthInput
from companion.service.engager import Engager, Phase
from companion.service.flightlog import FlightLog
from companion.service.forward import Forwarder
from companion.service.fusion import Snapshot, VehicleView
from companion.service.goal import Goal
from companion.service.journal import AutopilotWait
from companion.service.outcome import Outcome, Sent
from companion.service.peers import RESTART_S
from companion.service.pilot import Pilot, PlanInputs
from companion.service.recorder import Recorder, Stats
from companion.service.sdnotify import Notifier

log = logging.getLogger("companion")
RANGE_KINDS = RANGE_TYPES | {"range_image", "depth_image"}     # the range input counted in VehicleView.received
BRIDGE_RESTART_MS = round(RESTART_S * 1000)   # lockstep: a state this much before the last answered: a new bridge


class Service:
    def __init__(self, cfg: ServiceConfig, link: Link) -> None:
        self.cfg = cfg
        self.link = link
        self._t0 = time.monotonic()
        m = cfg.mavlink
        self.view = VehicleView(m.autopilot_system, m.autopilot_component, Tracker(cfg.perception), self.now,
                                sensor_sources=cfg.range_sources(), outage_s=cfg.failsafe.link_timeout_s)
        depth = cfg.perception.depth
        if depth.enabled:      # a depth camera: its frames are placed with the poses kept from now on
            self.view.depth = DepthInput(depth)
            if depth.forward_to_autopilot:    # ... and each one folded in goes to the autopilot too
                self.view.depth.forward = Forwarder(link, depth, cfg.perception, self.view)
        self.pilot = Pilot(cfg)
        self.policy = Policy.from_config(cfg)
        self.commander = Commander(link, m.autopilot_system, m.autopilot_component)
        self.engager = Engager(self.view, self.commander, cfg.engage, cfg.failsafe.require_range_source)
        self.streams = StreamRequests(self.view, link, m, self.now)
        self.recorder = Recorder(cfg, self.pilot.spec)
        self.outcome = Outcome(self.view, self.pilot, self.recorder, cfg.lockstep, self.now)   # the tick's records
        self.notifier = Notifier()
        self.autopilot_wait = AutopilotWait(m.autopilot_system, m.autopilot_component, m.url, self.notifier)
        if self.pilot.peers is not None:      # a fleet's vehicles: their messages, not the rangefinders' returns
            self.view.peers_at = self.pilot.peers.mask_at
        self.goals = Goal(cfg, self.view)         # as given (cfg.goal_frame) and as flown (goal_local)
        self._params_seen = -1                    # parameters seen when the limits were last read
        self.memory = Memory()
        self.announcer = Announcer(cfg, self.statustext, self.recorder, self.notifier)
        self._last_tick_wall = -float("inf")
        self.stopping = False                 # a clean stop is braking (tasks.hand_back): ticks send the brake
        self._last_state_tick_ms = -(10 ** 9)

    @staticmethod
    def loop_factory(cfg: ServiceConfig) -> Callable[[], asyncio.AbstractEventLoop]:
        """The event loop to run the service on: in lockstep one whose selector spins briefly before it
        blocks (companion/core/spin.py: lockstep SITL trades a message every few hundred microseconds, and
        a blocked process wakes too slowly for that); otherwise asyncio's own."""
        spin_s = cfg.lockstep_spin_ms / 1000.0 if cfg.lockstep else 0.0
        if spin_s <= 0:
            return asyncio.new_event_loop
        return lambda: asyncio.SelectorEventLoop(SpinSelector(spin_s))

    @classmethod
    async def create(cls, cfg: ServiceConfig, link: Link | None = None) -> Service:
        cfg.validate()
        # serial/TCP reader threads and the flight-log writer share the GIL with the loop: with CPython's default
        # 5 ms switch interval a state message can wait that long for the tick; 0.5 ms keeps it short
        sys.setswitchinterval(0.0005)
        if link is None:
            link = await asyncio.to_thread(MavlinkLink.from_config, cfg.mavlink, cfg.failsafe.link_timeout_s,
                                           cfg.range_sources())
        svc = cls(cfg, link)
        # Zenoh first: its range images are subscribed to before the first state is answered (however long
        # Zenoh takes to open, no tick runs before), and nothing is awaited between the link's start and
        # run()'s tasks, as without Zenoh
        if cfg.telemetry.enabled:
            await tasks.open_telemetry(svc)
        # answer the autopilot's first HEARTBEAT at once: a udpin link can only send once it has heard where
        # the autopilot is, and a lockstep bridge takes its first step once its client has spoken
        svc.view.on_first_heartbeat = svc.commander.heartbeat
        link.start(svc.receive)
        svc.notifier.ready()
        return svc

    # ---- what tests, tools and telemetry read --------------------------------------------------------
    @property
    def planner(self) -> Planner:
        return self.pilot.planner

    @planner.setter
    def planner(self, planner: Planner) -> None:
        self.pilot.planner = planner

    @property
    def prev(self) -> Setpoint | None:
        """The last planned setpoint."""
        return self.memory.prev

    @property
    def phase(self) -> Phase:
        return self.engager.phase

    @property
    def stats(self) -> Stats:
        return self.recorder.stats

    @property
    def flightlog(self) -> FlightLog:
        return self.recorder.flightlog

    @property
    def telemetry(self) -> Any:
        return self.recorder.telemetry

    @property
    def goal(self) -> FloatArray | None:
        """The goal as given, in cfg.goal_frame (goal_local(): as flown)."""
        return self.goals.given

    @goal.setter
    def goal(self, goal_m: FloatArray | None) -> None:
        self.goals.given = goal_m

    def set_goal(self, goal_m: FloatArray) -> None:
        """A new goal (config, CLI or Zenoh) in cfg.goal_frame: replan from here. One below min_altitude_m
        above home, or beyond telemetry.goal_max_dist_m, is refused (logged and said), the old goal kept."""
        goal = np.asarray(goal_m, dtype=np.float64)
        why = self.goals.problem(goal)
        if why is not None:                   # a flood of bad goals: one line (and STATUSTEXT) per interval
            if self.recorder.warnings.warn("goal refused", f"goal {goal.tolist()} refused: {why}"):
                self.statustext(f"companion: goal refused: {why}"[:50], M.MAV_SEVERITY_WARNING)
            return
        self.goals.given = goal
        self.memory = replace(self.memory, prev=None, arrived_said=False, arrived_hold=False)
        self.pilot.new_goal()
        log.info("goal set to %s (%s frame)", goal.tolist(), self.cfg.goal_frame)

    def goal_local(self) -> FloatArray | None:
        """The goal in the local frame the planners fly (companion.service.goal)."""
        return self.goals.local()

    def bad_input(self, why: str) -> None:
        """Zenoh input that could not be used: counted, and warned of at most once an interval."""
        self.view.dropped["zenoh"] += 1
        self.recorder.warnings.warn("zenoh input", f"dropped Zenoh input: {why}")

    def hear_peer(self, name: str, state: PeerState) -> None:
        """Another vehicle of the fleet spoke (on the loop, from Zenoh's thread)."""
        if self.pilot.peers is not None:
            self.pilot.peers.hear(name, state, self.now())

    def receive(self, msg: Any) -> None:
        """A message from the link: fusion stores it; a new state is ticked on at once, so a setpoint leaves
        as soon as the state that asks for it arrives, and the tick sees exactly the messages before it in the
        stream (SITL repeats)."""
        if self.view.handle(msg):
            self._on_state()

    def _on_state(self) -> None:
        """A state message: tick now (lockstep: every new one; otherwise one at least 0.9 of a rate_hz period
        after the last ticked, by the autopilot's own time_boot_ms, so a fast state stream drives setpoints
        no faster than about rate_hz, and a stream at rate_hz with some jitter still ticks on every state).

        In lockstep a state stamped as the one last answered is the bridge repeating it (it waited for the
        answer in vain): the answer goes out again, and the tick is not run twice on one state, so a slow
        or lost answer never changes the flight. An older stamp is a stale datagram; a much older one (over
        a second), a bridge that restarted."""
        ms = self.view.state_ms
        last = self._last_state_tick_ms
        if self.cfg.lockstep:
            if last - BRIDGE_RESTART_MS < ms <= last:
                self.commander.resend(ms)
                return
        elif 0 <= ms - last < 900.0 / self.cfg.rate_hz:
            return
        self._last_state_tick_ms = ms
        peers = self.pilot.peers if self.cfg.lockstep else None
        if peers is None:
            self.tick()
            return
        t = self.now()
        if ms <= last - BRIDGE_RESTART_MS:
            peers.restart(t)          # a new bridge: the fleet's states start afresh, as at start-up
        peers.sync()                  # the peers' states of the tick before (companion.service.peers)
        self.tick()
        peers.answered(t)

    def now(self) -> float:
        """Seconds on the service's clock: the vehicle's time_boot_ms in lockstep, else monotonic."""
        if self.cfg.lockstep:
            return self.view.sim_ms / 1000.0
        return time.monotonic() - self._t0

    # ---- sending --------------------------------------------------------------------------------
    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.commander.statustext(text, severity)

    def send_setpoint(self, pos_m: FloatArray, vel_mps: FloatArray, mode: str) -> None:
        v = self.view
        if v.dialect is None:
            return
        yaw = self.memory.yaw_hold_rad     # the heading held since engagement (mavlink/dialect.py)
        self.commander.setpoint(v.dialect, v.state_ms, pos_m, vel_mps, mode, yaw if yaw is not None else v.yaw_rad)
        self.stats.sent += 1

    def send_rates(self, sp: Setpoint) -> None:
        """SET_ATTITUDE_TARGET for a rate planner's setpoint (commander.thrust_field: the thrust's meaning)."""
        v = self.view
        if v.dialect is None or sp.rates_rad_s is None:
            return
        thrust = thrust_field(v.dialect, v.params, sp.climb_mps, float(v.vel_mps[2]), v.roll_rad, v.pitch_rad,
                              self.pilot.thrust)
        self.commander.rates(v.state_ms, sp.rates_rad_s, thrust)
        self.stats.sent += 1

    # ---- the tick ---------------------------------------------------------------------------------
    def tick(self) -> Sent | None:
        """One tick; nothing raised in it ends the service: an unexpected error is a planner failsafe. What
        it sends leaves together (Link.batch), and only then is the tick recorded from what it returned
        (Outcome.record: a fleet's shared state, then the flight log's line). In lockstep the bridge steps on as
        soon as the setpoint is in. Returns what was sent and why (None: nothing was decided: idle, a lost
        link, a failed tick)."""
        with self.link.batch():
            sent = self._tick_safely()
        self.outcome.record(sent)
        return sent

    def _tick_safely(self) -> Sent | None:
        try:
            return self._tick()
        except Exception:
            log.exception("tick failed; holding")
            t = self.now()
            self.announcer.set(Reason.PLANNER_ERROR, t)
            v = self.view
            if v.dialect is not None and (v.offboard or self.cfg.lockstep):
                with contextlib.suppress(Exception):
                    hold = self.memory.hold_m if self.memory.hold_m is not None else v.pos_m.copy()
                    self.memory = replace(self.memory, hold_m=hold)
                    self.send_setpoint(hold, np.zeros(3), POSITION)
            return None

    def _tick(self) -> Sent | None:
        """fusion -> checks -> guidance -> decision -> commands; what was decided and sent, if anything."""
        t = self.now()
        v = self.view
        snap = v.fuse(t)                     # the range messages stored since the last tick, into the tracker
        self.stats.ticks += 1
        self._last_tick_wall = time.monotonic()
        self.notifier.watchdog()             # systemd restarts us if the tick loop ever stalls
        trouble = self.recorder.log_trouble(t)
        if trouble is not None:
            self.statustext(f"companion: {trouble}"[:50], M.MAV_SEVERITY_WARNING)
        self.recorder.warnings.flush()
        if v.dialect is None:
            return None
        if self.cfg.lockstep:
            self.streams.step(t)
        if t - v.autopilot_t > self.cfg.failsafe.link_timeout_s and not self.cfg.lockstep:
            self.announcer.set(Reason.LINK_LOST, t)   # the autopilot's own offboard-loss failsafe takes over
            self.pilot.restart_path()
            self.recorder.beacon(t, snap.state, Reason.LINK_LOST)
            return None
        if self.stopping:                     # a clean stop: brake here, nothing planned
            if v.offboard:
                self.send_setpoint(v.pos_m.copy(), np.zeros(3), VELOCITY)
            return None
        auto = self.cfg.engage.auto
        if auto:
            self.engager.step(t)
        # auto-engage commands only once its own sequence is through (ArduCopter is in GUIDED from before
        # arming: setpoints during its takeoff would cut the climb short)
        # and only an armed vehicle off the ground (a disarmed one in OFFBOARD, after a restart or a stray mode
        # change, is not flying anything the service sends)
        phase = self.engager.phase
        flying = self.engager.flying()
        commanding = v.offboard and flying and phase is not Phase.RELEASED and (not auto or phase is Phase.ENGAGED)
        streaming = auto and flying and phase in (Phase.STREAM, Phase.SWITCH)
        if not (commanding or streaming or self.cfg.lockstep):
            self._idle(snap)
            return None
        if len(v.params) != self._params_seen:      # the autopilot's limits read: what guidance brakes with
            self._params_seen = len(v.params)
            self.pilot.autopilot_limits(v.dialect, v.params)
        d, inputs = self._decide(snap, commanding)
        self.memory = d.memory
        yaw = self.memory.yaw_hold_rad
        if self.pilot.look is not None and d.command is not None and yaw is not None:   # looks where it goes
            self.memory = replace(self.memory, yaw_hold_rad=self.pilot.heading(t, yaw, d.command))
        self.pilot.after(d.reason in FLYING)
        waits = d.reason is Reason.NOT_ENGAGED
        self.announcer.set(self.announcer.waiting(v, t) if waits else d.reason, t)
        sp = d.memory.prev
        if d.mode == RATES and sp is not None:
            self.send_rates(sp)
        else:
            self.send_setpoint(d.pos_m, d.vel_mps, d.mode)
        if d.command is not None and commanding:    # the meter measures how the vehicle follows what it flies
            self.pilot.sent(t, d.command, snap.state)
        return Sent(t, d, inputs, snap)

    def _idle(self, snap: Snapshot) -> None:
        """Not engaged: nothing latched; PX4 takes OFFBOARD only while setpoints already stream, so offer
        "hold here" until the pilot switches (it is ignored in every other mode)."""
        v, t = self.view, snap.t_s
        self.memory = replace(self.memory, hold_m=None, yaw_hold_rad=None)   # a later engagement starts afresh
        self.pilot.after(False)               # ... and so does its path (cruise, guard, meter: Pilot.after)
        self.announcer.set(self.announcer.waiting(v, t), t)
        assert v.dialect is not None
        sent = v.dialect.idle_hold_stream and snap.state_age_s <= self.cfg.failsafe.state_timeout_s   # fresh state only
        if sent:
            self.send_setpoint(snap.state.pos_m.copy(), np.zeros(3), POSITION)
        self.recorder.idle(t, snap.state, sent)

    def _decide(self, snap: Snapshot, commanding: bool) -> tuple[Decision, PlanInputs | None]:
        """The failsafe policy around the planner (and what the planner was given); the arrival is said
        once decided."""
        goal = self.goal_local()
        clear = check(snap, goal, self.memory, self.policy, commanding)
        if isinstance(clear, Decision):
            return clear, None
        assert goal is not None
        self.memory = clear.memory            # kept should the planning below raise (tick's holding path)
        if clear.released:
            log.info("pushed %.2f m from the goal: flying back", float(np.linalg.norm(snap.state.pos_m - goal)))
        planned, inputs = self.pilot.fly(snap, self.view, goal, clear.memory.prev,
                                         quiet=self.reason is Reason.PLANNER_ERROR)
        if inputs is not None:
            self.stats.compute_us.append(inputs.compute_us)
        d = decide(snap, goal, clear, planned, self.policy)
        if d.announce_arrival:
            self.statustext("companion: arrived at goal")
            log.info("arrived at goal %s", goal.tolist())
            self.recorder.status("arrived")
        return d, inputs

    @property
    def reason(self) -> Reason:
        """Why the service does what it does now (companion.service.announce)."""
        return self.announcer.reason

    # ---- tasks (companion.service.tasks) -------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Serve until `stop` is set (the background tasks under one TaskGroup), then hand back and close."""
        await tasks.serve(self, stop or asyncio.Event())

    def close(self) -> None:
        """Close the link, telemetry and the flight log; a flight log that lost records raises its
        FlightLogError (naming the file) once everything else is closed. What range input was folded in, and
        what was dropped, is logged first."""
        v = self.view
        heard = {k: n for k, n in sorted(v.received.items()) if k in RANGE_KINDS}
        log.info("range input folded in: %s; dropped: %s", heard or "none", dict(sorted(v.dropped.items())) or "none")
        self.link.close()
        self.notifier.close()
        if self.recorder.telemetry is not None:
            self.recorder.telemetry.close()
        self.recorder.flightlog.close()
