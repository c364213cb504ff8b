"""The service's one config model: frozen dataclasses from one TOML file, CLI overrides on top.

Every field is validated with a message that names it (deploy/companion.toml is the example).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.core.signing import load_key
from companion.core.tomlio import dataclass_from_table, read_toml
from companion.mavlink.address import parse_address, parse_url
from companion.perception.dvz_grid import parse_grid
from companion.perception.tracker import TrackerConfig
from companion.planning import all_param_names, all_planner_names
from companion.planning.cruise import SETPOINT_MODES, CruiseConfig
from companion.planning.escape import EscapeConfig
from companion.planning.reciprocal import ReciprocalConfig
from companion.telemetry.zenoh_link import TelemetryConfig
from companion.vehicle.airframe import AirframeError, load_airframe


class ConfigError(ValueError):
    """A service config value is wrong; the message names the field."""


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    url: str = "udpin:127.0.0.1:14540"
    system_id: int = 1
    component_id: int = 196              # MAV_COMP_ID_OBSTACLE_AVOIDANCE (191: ONBOARD_COMPUTER)
    autopilot_system: int = 1
    autopilot_component: int = 1
    heartbeat_hz: float = 1.0
    state_hz: float = 50.0
    scan_hz: float = 20.0
    signing_key_file: str = ""           # MAVLink 2 signing: a 32-byte key (raw or hex); "" = unsigned
    autopilot_address: str = ""          # udpin: talk only to HOST:PORT ("" = learn it from the first HEARTBEAT)
    # besides the autopilot, who may send range messages (DISTANCE_SENSOR, OBSTACLE_DISTANCE[_3D]):
    # None = the companion's own system_id with MAV_COMP_ID_PERIPHERAL (158) and OBSTACLE_AVOIDANCE (196),
    # where depth-camera and lidar drivers send from; TOML: sensor_sources = [[1, 158], [1, 196]]
    sensor_sources: tuple[tuple[int, int], ...] | None = None

    def range_sources(self) -> frozenset[tuple[int, int]]:
        """The (system, component) pairs whose range messages are read, the autopilot's own aside."""
        if self.sensor_sources is None:
            return frozenset({(self.system_id, 158), (self.system_id, 196)})
        return frozenset(self.sensor_sources)


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    name: str = "apf-cc"
    preset: str = ""
    params: tuple[tuple[str, float], ...] = ()
    setpoint_mode: str = "cruise"        # cruise | position | position+velocity | velocity
    model: str = ""                      # gnn: the trained model file ("" -> models/gnn-72x36.pt)
    grid: str = ""                       # gnn: the DVZ grid the model must have ("" -> 72x36), e.g. "360x180"


@dataclass(frozen=True, slots=True)
class EngageConfig:
    auto: bool = False                   # SITL/bench: arm, take off, stream, switch mode ourselves
    takeoff_alt_m: float = 1.0           # above home
    climb_timeout_s: float = 10.0        # after this long climbing, a climb that has stopped short is done


@dataclass(frozen=True, slots=True)
class FailsafeConfig:
    state_timeout_s: float = 0.3
    range_timeout_s: float = 0.5
    range_speed_cap_mps: float = 0.0     # > 0: on stale range data cap speed instead of holding
    link_timeout_s: float = 1.5


@dataclass(frozen=True, slots=True)
class LogConfig:
    path: str = "out/flight.jsonl"
    max_bytes: int = 50_000_000
    backups: int = 3


@dataclass(frozen=True, slots=True)
class FleetConfig:
    """Sharing state and intent with the other vehicles of a fleet over Zenoh ([telemetry] carries it).

    On, the service publishes its position, chosen velocity and hull every tick on companion/<vehicle>/state
    and plans around every other vehicle's (companion.service.peers, companion.planning.reciprocal: each
    takes its half of an avoidance). A peer silent for peer_timeout_s is left to the rangefinders."""

    enabled: bool = False
    peer_timeout_s: float = 0.5
    margin_m: float = 0.1                # added to a peer's radius (the best of 0-0.3 m in the fleet harness)
    peer_share: float = 0.5              # the part of an avoidance a yielding peer is expected to take
    match_m: float = 0.3                 # a sensed obstacle this near a fresh peer's hull is that peer
    # the cruise speed while sharing, where the top-level cruise_speed_mps is 0 (the airframe's): 1.2 m/s was
    # the best of 1.0/1.2/1.5 over the fleet scenarios (README, Fleet); the fleet harness flies it too
    cruise_speed_mps: float = 1.2
    # where this vehicle's local frame (its autopilot's origin, usually home) lies in the fleet's shared ENU
    # frame: states are shared in that frame. 0 where every vehicle has one frame (motion capture); the SITL
    # fleet sets each vehicle's spawn point (the bridge's local frames start at each vehicle's home)
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # the fleet's other vehicles by name, where they are known up front (a SITL fleet): in lockstep the service
    # answers its first state only once each one's Zenoh session is up, and every tick waits for each one's
    # state of the tick before (companion.service.peers: the same flight every run). Others are heard as they come
    peers: tuple[str, ...] = ()

    def reciprocal(self) -> ReciprocalConfig:
        return ReciprocalConfig(self.peer_timeout_s, margin_m=self.margin_m, peer_share=self.peer_share)


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    vehicle: str = "sim"
    rate_hz: float = 50.0
    lockstep: bool = False               # SITL: tick on each state message, stamp setpoints with its time
    lockstep_spin_ms: float = 1.0        # lockstep only: poll this long before the event loop blocks (core/spin.py)
    goal_m: tuple[float, float, float] | None = None
    goal_tolerance_m: float = 0.1
    goal_release_m: float = 1.0          # once arrived, the goal is held until the vehicle is pushed this far
    airframe: str = "ardrone2-indoor"    # braking deceleration and default cruise speed (companion/vehicle/airframes)
    cruise_speed_mps: float = 0.0        # 0: the airframe's cruise_speed_mps
    cruise: CruiseConfig = field(default_factory=CruiseConfig)
    escape: EscapeConfig = field(default_factory=EscapeConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    engage: EngageConfig = field(default_factory=EngageConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    perception: TrackerConfig = field(default_factory=TrackerConfig)
    log: LogConfig = field(default_factory=LogConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)

    def validate(self) -> ServiceConfig:
        def need(ok: bool, name: str, value: object, why: str) -> None:
            if not ok:
                raise ConfigError(f"service config: {name}={value!r} {why}")

        need(math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 240.0, "rate_hz", self.rate_hz,
             "must be in [1, 240]")
        need(math.isfinite(self.lockstep_spin_ms) and 0.0 <= self.lockstep_spin_ms <= 50.0, "lockstep_spin_ms",
             self.lockstep_spin_ms, "must be in [0, 50] ms")
        need(bool(self.vehicle) and "/" not in self.vehicle, "vehicle", self.vehicle, "must be a name without '/'")
        if self.goal_m is not None:
            need(len(self.goal_m) == 3 and all(math.isfinite(v) for v in self.goal_m), "goal_m", self.goal_m,
                 "must be 3 finite numbers (ENU, m)")
        need(math.isfinite(self.goal_tolerance_m) and 0 < self.goal_tolerance_m <= 10, "goal_tolerance_m",
             self.goal_tolerance_m, "must be in (0, 10] m")
        m = self.mavlink
        try:
            parse_url(m.url)
        except ValueError as e:
            raise ConfigError(f"service config: {e}") from None
        for name in ("system_id", "autopilot_system"):
            need(1 <= getattr(m, name) <= 255, f"mavlink.{name}", getattr(m, name), "must be 1-255")
        need(1 <= m.component_id <= 255, "mavlink.component_id", m.component_id, "must be 1-255")
        need(1 <= m.autopilot_component <= 255, "mavlink.autopilot_component", m.autopilot_component,
             "must be 1-255 (the autopilot's own component, usually 1)")
        for pair in m.sensor_sources or ():
            need(len(pair) == 2 and 1 <= pair[0] <= 255 and 1 <= pair[1] <= 255, "mavlink.sensor_sources", pair,
                 "must be [system, component], each 1-255")
        for name in ("heartbeat_hz", "state_hz", "scan_hz"):
            v = getattr(m, name)
            need(math.isfinite(v) and 0.1 <= v <= 500, f"mavlink.{name}", v, "must be in [0.1, 500] Hz")
        try:
            if m.signing_key_file:
                load_key(m.signing_key_file, "mavlink.signing_key_file", warn=False)
            if m.autopilot_address:
                parse_address(m.autopilot_address, "mavlink.autopilot_address")
        except ValueError as e:
            raise ConfigError(f"service config: {e}") from None
        need(not m.autopilot_address or m.url.startswith(("udpin:", "udp:")), "mavlink.autopilot_address",
             m.autopilot_address, f"is for udpin: URLs only (mavlink.url={m.url!r} has one peer already)")
        p = self.planner
        need(p.name in all_planner_names(), "planner.name", p.name, f"must be one of {all_planner_names()}")
        need(not p.model or Path(p.model).is_file(), "planner.model", p.model, "is not a file")
        need(not p.grid or p.name == "gnn", "planner.grid", p.grid, "is a gnn setting")
        if p.grid:
            try:
                parse_grid(p.grid)
            except ValueError as e:
                raise ConfigError(f"service config: planner.grid: {e}") from None
        need(p.setpoint_mode in SETPOINT_MODES, "planner.setpoint_mode", p.setpoint_mode,
             f"must be one of {', '.join(SETPOINT_MODES)}")
        need(math.isfinite(self.goal_release_m) and self.goal_tolerance_m < self.goal_release_m <= 100,
             "goal_release_m", self.goal_release_m, "must be above goal_tolerance_m and at most 100 m")
        need(math.isfinite(self.cruise_speed_mps) and 0 <= self.cruise_speed_mps <= 30, "cruise_speed_mps",
             self.cruise_speed_mps, "must be in [0, 30] m/s (0: the airframe's)")
        try:
            load_airframe(self.airframe)
        except AirframeError as e:
            raise ConfigError(f"service config: airframe: {e}") from None
        need(all(isinstance(item, tuple) and len(item) == 2 for item in p.params), "planner.params", list(p.params),
             "must be a table of NAME = number, e.g. params = { A = 50.0, C = 40.0 }")
        for k, _ in p.params:
            need(k in all_param_names(), "planner.params", k, f"is not a parameter; known: {all_param_names()}")
        need(0.2 <= self.engage.takeoff_alt_m <= 50, "engage.takeoff_alt_m", self.engage.takeoff_alt_m,
             "must be in [0.2, 50]")
        need(math.isfinite(self.engage.climb_timeout_s) and 1 <= self.engage.climb_timeout_s <= 300,
             "engage.climb_timeout_s", self.engage.climb_timeout_s, "must be in [1, 300] s")
        f = self.failsafe
        for name in ("state_timeout_s", "range_timeout_s", "link_timeout_s"):
            v = getattr(f, name)
            need(math.isfinite(v) and 0 < v <= 60, f"failsafe.{name}", v, "must be in (0, 60] s (a failsafe "
                 "cannot be switched off by a huge timeout)")
        need(math.isfinite(f.range_speed_cap_mps) and 0 <= f.range_speed_cap_mps <= 20,
             "failsafe.range_speed_cap_mps", f.range_speed_cap_mps, "must be in [0, 20] m/s")
        why = _log_path_problem(self.log.path)
        need(why is None, "log.path", self.log.path, why or "")
        need(self.log.max_bytes >= 10_000, "log.max_bytes", self.log.max_bytes, "must be >= 10000")
        need(0 <= self.log.backups <= 1000, "log.backups", self.log.backups, "must be in [0, 1000]")
        try:
            self.perception.validate()
            self.telemetry.validate()
            self.cruise.validate()
            self.escape.validate()
            self.fleet.reciprocal().validate("fleet")
        except ValueError as e:
            raise ConfigError(f"service config: {e}") from None
        fl = self.fleet
        need(math.isfinite(fl.match_m) and 0 <= fl.match_m <= 5, "fleet.match_m", fl.match_m, "must be in [0, 5] m")
        need(math.isfinite(fl.cruise_speed_mps) and 0 < fl.cruise_speed_mps <= 20, "fleet.cruise_speed_mps",
             fl.cruise_speed_mps, "must be in (0, 20] m/s")
        need(len(fl.origin_m) == 3 and all(math.isfinite(v) and abs(v) <= 1e5 for v in fl.origin_m), "fleet.origin_m",
             fl.origin_m, "must be 3 finite numbers (ENU, m)")
        need(all(p and "/" not in p and "*" not in p for p in fl.peers) and len(set(fl.peers)) == len(fl.peers)
             and self.vehicle not in fl.peers, "fleet.peers", fl.peers,
             "must be distinct vehicle names without '/' or '*', not this vehicle's own")
        need(not fl.enabled or self.telemetry.enabled, "fleet.enabled", fl.enabled,
             "needs telemetry.enabled = true (the fleet's states travel on Zenoh)")
        return self


def _sensor_sources(raw: Any, where: str) -> tuple[tuple[int, int], ...]:
    """[[system, component], ...] from TOML as pairs of ints (ranges are checked by validate)."""
    ok = isinstance(raw, list) and all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in p)
        for p in raw)
    if not ok:
        raise ConfigError(f"{where}: mavlink.sensor_sources={raw!r} must be a list of [system, component] "
                          "integer pairs, e.g. [[1, 158], [1, 196]]")
    return tuple((int(p[0]), int(p[1])) for p in raw)


def _log_path_problem(path: str) -> str | None:
    """Why the flight log could not be written at `path` (None: it can), checked before anything opens."""
    if not path:
        return "is empty (the flight log needs a file)"
    p = Path(path)
    if p.is_dir():
        return "is a directory, not a file"
    if p.exists():
        return None if os.access(p, os.W_OK) else "is not writable"
    if p.parent.is_dir():
        return None if os.access(p.parent, os.W_OK | os.X_OK) else f"cannot be created: {str(p.parent)!r} is " \
            "not writable"
    for parent in p.parents:       # a missing directory is made at start (or by systemd's LogsDirectory=), but
        if parent.exists():        # not through a file
            return None if parent.is_dir() else f"cannot be created: {str(parent)!r} is not a directory"
    return None


def load_service_config(path: str | Path | None, **overrides: Any) -> ServiceConfig:
    """Config from TOML (or defaults) with CLI overrides (None values are ignored)."""
    data: dict[str, Any] = {}
    where = "defaults"
    if path is not None:
        where = str(path)
        data = read_toml(path, ConfigError, "config file")
    sections = {"mavlink": MavlinkConfig, "planner": PlannerConfig, "engage": EngageConfig,
                "failsafe": FailsafeConfig, "perception": TrackerConfig, "log": LogConfig,
                "telemetry": TelemetryConfig, "cruise": CruiseConfig, "escape": EscapeConfig, "fleet": FleetConfig}
    top = {f.name for f in fields(ServiceConfig)} - set(sections)
    unknown = sorted(set(data) - top - set(sections))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(top | set(sections))}")
    kw: dict[str, Any] = {k: data[k] for k in top if k in data}
    base = ServiceConfig()
    for k, v in kw.items():         # TOML types: a string "no" must never read as lockstep = true
        d = getattr(base, k)
        if k == "goal_m" or (isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool)):
            continue
        if type(v) is not type(d):
            raise ConfigError(f"{where}: {k}={v!r} must be a {type(d).__name__}")
    if "goal_m" in kw:
        g = kw["goal_m"]
        if not (isinstance(g, list) and len(g) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in g)):
            raise ConfigError(f"{where}: goal_m={g!r} must be [x, y, z] (ENU, m)")
        kw["goal_m"] = (float(g[0]), float(g[1]), float(g[2]))
    table = data.get("mavlink", {})
    sources = table.pop("sensor_sources", None) if isinstance(table, dict) else None
    for name, cls in sections.items():
        kw[name] = dataclass_from_table(data.get(name, {}), cls, where, name, ConfigError)
    if sources is not None:
        kw["mavlink"] = replace(kw["mavlink"], sensor_sources=_sensor_sources(sources, where))
    for k, v in overrides.items():
        if v is None:
            continue
        if "." in k:
            sec, sub = k.split(".", 1)
            kw[sec] = replace(kw[sec], **{sub: v})
        else:
            kw[k] = v
    try:
        cfg = ServiceConfig(**kw)
    except TypeError as e:
        raise ConfigError(f"{where}: {e}") from None
    return cfg.validate()
