"""The bridge: physics, autopilot, sensors, MAVLink face and clock wired into one loop."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from companion.core.spin import wait_readable
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import load_scenario
from hil_bridge.autopilot import Autopilot
from hil_bridge.clock import SimClock
from hil_bridge.config import BridgeConfig, ConfigError
from hil_bridge.groundtruth import GroundTruthLog
from hil_bridge.mavlink_face import M, MavlinkFace
from hil_bridge.mavlink_link import Link
from hil_bridge.modes import Mode
from hil_bridge.params import ParamStore, param_specs
from hil_bridge.physics import Physics
from hil_bridge.ports import bind_error
from hil_bridge.sensors import Scan, Sensors
from hil_bridge.streaming import DEFAULT_INTERVALS
from hil_bridge.zenoh_pub import ZenohPublisher


def _bind(cfg: BridgeConfig) -> list[Link]:
    """Every link bound, or none: a port in use is a ConfigError naming the link and the port."""
    links: list[Link] = []
    for lk in cfg.links:
        try:
            links.append(Link(lk))
        except OSError as e:
            for done in links:
                done.close()
            raise ConfigError(bind_error(lk, e)) from None
    return links


@dataclass
class Bridge:
    cfg: BridgeConfig
    physics: Physics
    autopilot: Autopilot
    sensors: Sensors
    face: MavlinkFace
    clock: SimClock
    log: GroundTruthLog | None
    zenoh: ZenohPublisher | None = None
    steps: int = 0

    def __post_init__(self) -> None:
        self._sensor_every = max(1, round(self.cfg.physics_hz / self.cfg.sensors.rate_hz))

    @classmethod
    def create(cls, cfg: BridgeConfig) -> Bridge:
        cfg.validate()
        scenario = load_scenario(cfg.scenario, cfg.seed)
        af = load_airframe(cfg.airframe)
        params = ParamStore(param_specs(af))
        for name, value in cfg.params:
            why = params.set(name, value)
            if why:
                raise ConfigError(f"bridge config: params.{why}")
        physics = Physics(scenario, af, cfg.physics_hz, cfg.gui, spawn_on_ground=cfg.spawn == "ground",
                          motion_from_start=cfg.motion_start == "start")
        autopilot = Autopilot(af, params, physics)
        sensors = Sensors(cfg.sensors, physics, af.collision_radius_m)
        dt = 1.0 / cfg.physics_hz
        # lockstep needs the next state out before it waits: lead spans at least one state period in steps
        state_period = math.ceil(DEFAULT_INTERVALS[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] / dt - 1e-9) * dt
        clock = SimClock(dt, cfg.lockstep, max(params["SIM_LOCK_LEAD"], state_period + 1e-9), cfg.speed)
        try:
            links = _bind(cfg)
        except ConfigError:
            physics.close()
            raise
        face = MavlinkFace(links, autopilot, params, clock, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m,
                           sensor_period_s=1.0 / cfg.sensors.rate_hz,
                           scan_range_m=(cfg.sensors.scan_min_m, cfg.sensors.scan_range_m),
                           down_range_m=cfg.sensors.down_range_m, beam_range_m=cfg.sensors.beam_range_m)
        try:
            log = GroundTruthLog(cfg.ground_truth, cfg.ground_truth_flush_rows,
                                 round(cfg.ground_truth_max_mb * 1e6)) if cfg.ground_truth else None
        except OSError as e:
            for lk in links:
                lk.close()
            physics.close()
            raise ConfigError(f"bridge config: ground_truth={cfg.ground_truth!r}: {e.strerror or e}") from None
        zen = ZenohPublisher(cfg.zenoh) if cfg.zenoh.enabled else None
        return cls(cfg, physics, autopilot, sensors, face, clock, log, zen)

    def step(self) -> None:
        """One physics step: publish what is due at t, then advance to t + dt."""
        st = self.physics.state()
        scan: Scan | None = self.sensors.scan(st) if self.steps % self._sensor_every == 0 else None
        self.face.publish(st, scan)
        self.face.apply_due(st.t_s)
        contacts = self.physics.contacts()
        motors = self.autopilot.update(st, contacts)
        offboard = self.autopilot.mode is Mode.OFFBOARD
        if offboard:
            self.physics.start_motion()
        contact = ";".join(c.obstacle for c in contacts) if contacts else ""
        if self.log is not None:
            self.log.write(st, self.physics.rotor_speeds(), self.autopilot.mode.value, self.autopilot.armed,
                           self.autopilot.setpoint if offboard else None, contact)
        if self.zenoh is not None:
            self.zenoh.ground_truth(st, self.physics.rotor_speed_rad_s, self.autopilot.mode.value,
                                    self.autopilot.armed, contact)
            if scan is not None and scan.image3d_m is not None and scan.image3d_quat is not None:
                self.zenoh.range_image(st, scan.image3d_m, scan.image3d_quat)
        self.physics.step(motors, st)
        self.clock.advance()
        self.steps += 1

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve until `stop` is set, or for cfg.duration_s of simulated time.

        Lockstep reads its sockets only when the grant runs out (and at least every 50 ms of
        simulated time): a stamped setpoint always arrives before the time it applies at (its
        stamp + lead is past the grant in force when it was sent), so reading later changes no
        result, and the loop saves two empty socket reads a step.
        """
        stop = stop or threading.Event()
        end = self.cfg.duration_s
        socks = self.face.links
        lockstep = self.clock.lockstep
        spin_s = self.cfg.lockstep_spin_ms / 1000.0 if lockstep else 0.0
        read_every = max(1, round(0.05 * self.cfg.physics_hz))
        while not stop.is_set() and (end is None or self.clock.t_s < end - 1e-9):
            wait = self.clock.wait_s()
            if wait > 0:
                ready = wait_readable(socks, min(wait, 0.2), spin_s)
                if not ready and lockstep and self.steps:
                    self.face.repeat_state()    # a client that joins late still hears where we are
                self.face.poll(ready)
            elif not lockstep or self.steps % read_every == 0:
                self.face.poll()
            if self.clock.may_step():
                self.step()

    def close(self) -> None:
        for link in self.face.links:
            link.close()
        if self.log is not None:
            self.log.close()
        if self.zenoh is not None:
            self.zenoh.close()
        self.physics.close()
