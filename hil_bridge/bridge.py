"""The bridge: physics, autopilot, sensors, MAVLink face and clock wired into one loop."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.core.spin import wait_readable
from companion.vehicle.airframe import Airframe, load_airframe
from companion.vehicle.estimator import Estimator
from companion.world.scenario import is_fleet, load_fleet, load_scenario
from hil_bridge.autopilot import Autopilot
from hil_bridge.body import Body, RigidState
from hil_bridge.clock import SimClock
from hil_bridge.config import BridgeConfig, ConfigError
from hil_bridge.depth import DepthCamera
from hil_bridge.groundtruth import GroundTruthLog
from hil_bridge.mavlink_face import M, MavlinkFace
from hil_bridge.mavlink_link import Link, LinkConfig
from hil_bridge.modes import Mode
from hil_bridge.params import ParamStore, param_specs
from hil_bridge.physics import Physics
from hil_bridge.ports import MAX_REMOTE_SHIFT, bind_error, with_ports
from hil_bridge.ros2_pub import DepthPublisher
from hil_bridge.sensors import Scan, Sensors
from hil_bridge.streaming import DEFAULT_INTERVALS
from hil_bridge.zenoh_pub import ZenohPublisher

REPEAT_S = 0.2          # lockstep: a wait this long in vain and the states owed go out again
# ... until the client first speaks: it hears the first state within this of binding its port (a service takes
# 0.4 s to start, and the state it waits for came on average 0.1 s after at REPEAT_S)
JOIN_REPEAT_S = 0.02
# lockstep with Zenoh: the run's first step waits this long at most for a subscriber to the range images (a
# service subscribes as it starts; an image Zenoh dropped for want of one would leave its first scans to chance)
IMAGE_SUBSCRIBER_WAIT_S = 5.0


def _bind(configs: tuple[LinkConfig, ...], sysid: int = 1) -> list[Link]:
    """Every link bound, or none: a port in use is a ConfigError naming the link and the port."""
    links: list[Link] = []
    for lk in configs:
        try:
            links.append(Link(lk, sysid=sysid))
        except OSError as e:
            for done in links:
                done.close()
            raise ConfigError(bind_error(lk, e)) from None
    return links


def _unit(cfg: BridgeConfig, af: Airframe, physics: Physics, index: int, name: str, n: int) -> Unit:
    """Vehicle `index` of `n`: its own parameters, autopilot (the configured profile, its estimator seeded by the
    scenario's seed and the vehicle's index), sensors, clock, links and ground-truth log."""
    profile = cfg.autopilot.load()
    params = ParamStore(param_specs(af, profile))
    for pname, value in cfg.params:
        why = params.set(pname, value)
        if why:
            raise ConfigError(f"bridge config: params.{why}")
    body = physics.bodies[index]
    dt = 1.0 / cfg.physics_hz
    errs = cfg.autopilot.estimator_config(profile)
    estimator = None if errs is None else Estimator(errs, dt, cfg.seed, index)
    autopilot = Autopilot(af, params, body, profile=profile, estimator=estimator)
    sensors = Sensors(cfg.sensors, body, af.collision_radius_m)
    # lockstep needs the next state out before it waits: lead spans at least one state period in steps
    state_period = math.ceil(DEFAULT_INTERVALS[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] / dt - 1e-9) * dt
    clock = SimClock(dt, cfg.lockstep, max(params["SIM_LOCK_LEAD"], state_period + 1e-9), cfg.speed,
                     overlap=not cfg.zenoh.enabled)       # a range image on Zenoh keeps the client in step
    links = _bind(with_ports(cfg.links, index) if n > 1 else cfg.links, sysid=index + 1)
    face = MavlinkFace(links, autopilot, params, clock, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m,
                       sensor_period_s=1.0 / cfg.sensors.rate_hz,
                       scan_range_m=(cfg.sensors.scan_min_m, cfg.sensors.scan_range_m), scan=cfg.sensors.scan,
                       down_range_m=cfg.sensors.down_range_m, beam_range_m=cfg.sensors.beam_range_m)
    try:
        log = GroundTruthLog(ground_truth_path(cfg.ground_truth, index), cfg.ground_truth_flush_rows,
                             round(cfg.ground_truth_max_mb * 1e6)) if cfg.ground_truth else None
    except OSError:
        for lk in links:
            lk.close()
        raise
    return Unit(name, body, autopilot, sensors, face, clock, log)


@dataclass
class Unit:
    """One vehicle of the bridge: its body in the world, its autopilot, sensors, MAVLink face (links on its
    PX4 SITL instance's ports, system id instance + 1), lockstep clock and ground-truth log."""

    name: str
    body: Body
    autopilot: Autopilot
    sensors: Sensors
    face: MavlinkFace
    clock: SimClock
    log: GroundTruthLog | None

    def close(self) -> None:
        for link in self.face.links:
            link.close()
        if self.log is not None:
            self.log.close()


def _vehicles(cfg: BridgeConfig) -> tuple[Any, list[tuple[str, tuple[float, float, float]]]]:
    """The world's scenario and its vehicles (name, start): a fleet scenario lists several, any other one."""
    if is_fleet(cfg.scenario):
        fleet = load_fleet(cfg.scenario)
        if len(fleet.vehicles) > MAX_REMOTE_SHIFT + 1:
            raise ConfigError(f"bridge config: scenario={cfg.scenario!r} has {len(fleet.vehicles)} vehicles; PX4 "
                              f"SITL's port convention gives distinct offboard client ports to {MAX_REMOTE_SHIFT + 1}")
        return fleet, [(v.name, v.start_m) for v in fleet.vehicles]
    scenario = load_scenario(cfg.scenario, cfg.seed)
    return scenario, [("vehicle1", scenario.start_m)]


def ground_truth_path(path: str, index: int) -> str:
    """Vehicle `index`'s ground-truth CSV: the configured path for the first, NAME_2.csv... for the rest."""
    if index == 0:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}_{index + 1}{p.suffix}"))


@dataclass
class Bridge:
    cfg: BridgeConfig
    physics: Physics
    units: list[Unit]
    zenoh: ZenohPublisher | None = None
    steps: int = 0
    # the first vehicle's depth camera and its ROS 2 publishers on the Zenoh session ([depth] enabled)
    camera: DepthCamera | None = None
    camera_pub: DepthPublisher | None = None

    def __post_init__(self) -> None:
        self._sensor_every = max(1, round(self.cfg.physics_hz / self.cfg.sensors.rate_hz))
        self._camera_every = max(1, round(self.cfg.physics_hz / self.cfg.depth.rate_hz))

    # the first vehicle's parts (a single-vehicle bridge has only it)
    @property
    def autopilot(self) -> Autopilot:
        return self.units[0].autopilot

    @property
    def sensors(self) -> Sensors:
        return self.units[0].sensors

    @property
    def face(self) -> MavlinkFace:
        return self.units[0].face

    @property
    def clock(self) -> SimClock:
        return self.units[0].clock

    @property
    def log(self) -> GroundTruthLog | None:
        return self.units[0].log

    @classmethod
    def create(cls, cfg: BridgeConfig) -> Bridge:
        cfg.validate()
        world, vehicles = _vehicles(cfg)
        if len(vehicles) > 1 and cfg.zenoh.enabled:
            raise ConfigError("bridge config: zenoh.enabled publishes one vehicle's ground truth; a fleet "
                              f"scenario ({cfg.scenario!r}, {len(vehicles)} vehicles) needs it off")
        af = load_airframe(cfg.airframe)
        physics = Physics(world, af, cfg.physics_hz, cfg.gui, spawn_on_ground=cfg.spawn == "ground",
                          motion_from_start=cfg.motion_start == "start", starts_m=[v[1] for v in vehicles],
                          vehicle_names=[v[0] for v in vehicles])
        units: list[Unit] = []
        try:
            for i, (name, _) in enumerate(vehicles):
                units.append(_unit(cfg, af, physics, i, name, len(vehicles)))
        except (ConfigError, OSError) as e:
            for u in units:
                u.close()
            physics.close()
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(f"bridge config: ground_truth={cfg.ground_truth!r}: {e.strerror or e}") from None
        zen = ZenohPublisher(cfg.zenoh) if cfg.zenoh.enabled else None
        camera = pub = None
        if cfg.depth.enabled and zen is not None:     # validate(): a camera needs Zenoh
            camera = DepthCamera(cfg.depth, physics.cid)
            pub = DepthPublisher(zen.session, cfg.depth, camera.intr, cfg.zenoh.vehicle)
        return cls(cfg, physics, units, zen, camera=camera, camera_pub=pub)

    def step(self) -> None:
        """One physics step: every vehicle publishes what is due at t and runs its autopilot; the world then
        advances to t + dt."""
        sensing = self.steps % self._sensor_every == 0
        states: list[RigidState] = []
        motors: list[Any] = []
        zenoh = self.zenoh
        for u in self.units:
            body, face, ap = u.body, u.face, u.autopilot
            st = body.state()
            scan: Scan | None = u.sensors.scan(st) if sensing else None
            face.publish(st, scan)
            face.apply_due(st.t_s)
            contacts = body.contacts(st)
            motors.append(ap.update(st, contacts))
            states.append(st)
            mode = ap.mode
            offboard = mode is Mode.OFFBOARD
            if offboard:
                self.physics.start_motion()
            contact = ";".join(c.obstacle for c in contacts) if contacts else ""
            if u.log is not None:
                u.log.write(st, body.rotor_speeds(), mode.value, ap.armed, ap.setpoint if offboard else None, contact,
                            ap.estimate(st)[0])
            if zenoh is not None:
                zenoh.ground_truth(st, body.rotor_speed_rad_s, mode.value, ap.armed, contact)
                if scan is not None and scan.image3d_m is not None and scan.image3d_quat is not None:
                    zenoh.range_image(st, scan.image3d_m, scan.image3d_quat)
                if self.camera is not None and self.camera_pub is not None and self.steps % self._camera_every == 0:
                    self.camera_pub.publish(self.camera.capture(st))
        self.physics.step_all(motors, states)
        for u in self.units:
            u.clock.advance()
        self.steps += 1

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve until `stop` is set, or for cfg.duration_s of simulated time.

        Lockstep reads its sockets when a step must wait for an answer (SimClock.may_step) and at
        least every 50 ms of simulated time: a stamped setpoint takes effect at its stamp + lead and a
        command with the setpoint after it, and no step runs before what is due by it has arrived, so
        reading later changes no result, and the loop saves two empty socket reads a step. Waiting in
        vain for REPEAT_S (JOIN_REPEAT_S until its lockstep client first speaks), it repeats the states
        still owed (MavlinkFace.repeat_state). No step runs before every lockstep client has spoken (until
        then the bridge sends HEARTBEATs, so a client that listens learns where it is): a client bound late
        would miss the first steps' messages, and its flight would depend on when it started. With Zenoh the
        first step waits until the range images have a subscriber (at most IMAGE_SUBSCRIBER_WAIT_S), so the
        client gets every image from the first on. With
        several vehicles the world steps once every vehicle's client has granted the step.
        """
        stop = stop or threading.Event()
        end = math.inf if self.cfg.duration_s is None else self.cfg.duration_s - 1e-9
        units = self.units
        socks = [lk for u in units for lk in u.face.links]
        lead = self.clock
        lockstep = lead.lockstep
        spin_s = self.cfg.lockstep_spin_ms / 1000.0 if lockstep else 0.0
        read_every = max(1, round(0.05 * self.cfg.physics_hz))
        # asked once a step where it decides (a tenth of a step's cost at 50x); one vehicle's clock directly
        may_step = lead.may_step if len(units) == 1 else lambda: all(u.clock.may_step() for u in units)
        if lockstep and self.zenoh is not None:
            self.zenoh.await_image_subscriber(IMAGE_SUBSCRIBER_WAIT_S, stop)
        while lead.t_s < end and not stop.is_set():
            if lockstep:                 # it waits only when a step may not run, and for its clients to speak
                joined = all(u.face.heard_client for u in units)
                go = joined and may_step()
                wait = 0.0 if go else REPEAT_S if joined else JOIN_REPEAT_S
            else:                        # real time: until the next step is due
                go, wait = False, max(u.clock.wait_s() for u in units)
            if wait > 0:
                ready = wait_readable(socks, min(wait, REPEAT_S), spin_s)
                for u in units:
                    owed = not u.face.heard_client or (self.steps and not u.clock.may_step())
                    if not ready and lockstep and owed:
                        u.face.repeat_state()    # a client that joins late still hears where we are
                    u.face.poll(ready if len(units) == 1 else [lk for lk in ready if lk in u.face.links])
                go = may_step() and (not lockstep or all(u.face.heard_client for u in units))
            elif not lockstep or self.steps % read_every == 0:
                for u in units:
                    u.face.poll()
                go = may_step()
            if go:
                self.step()

    def close(self) -> None:
        for u in self.units:
            u.close()
        if self.camera_pub is not None:
            self.camera_pub.close()
        if self.zenoh is not None:
            self.zenoh.close()
        self.physics.close()
