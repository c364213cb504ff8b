"""The service's one config model: frozen dataclasses from one TOML file, CLI overrides on top.

Every field declares what it may hold and each config what must hold between its fields (companion.core.fields);
a wrong value is a ConfigError that names it (deploy/companion.toml is the example).
"""

from __future__ import annotations

import ipaddress
import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.core.errors import ConfigError as ConfigError
from companion.core.extras import require
from companion.core.fields import Checked, Rule, bounded, checked, like, one_of, vector
from companion.core.signing import load_key
from companion.core.tomlio import dataclass_from_table, read_toml
from companion.mavlink.address import parse_address, parse_url
from companion.perception.depth import DepthInputConfig
from companion.perception.dvz_grid import parse_grid
from companion.perception.tracker import TrackerConfig
from companion.planning import AUTO, all_param_names, planner_choices
from companion.planning.cruise import SETPOINT_MODES, CruiseConfig
from companion.planning.escape import EscapeConfig
from companion.planning.reciprocal import ReciprocalConfig
from companion.telemetry.zenoh_link import (
    TelemetryConfig,
    bounds_problem,
    box_from_toml,
    is_number,
    session_config,
)
from companion.vehicle.airframe import load_airframe

GOAL_FRAMES = ("home", "local")


def _is_name(v: object) -> bool:
    return isinstance(v, str) and bool(v) and "/" not in v


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _signing_key(path: str, name: str) -> None:
    if path:
        load_key(path, name, warn=False)


def _autopilot_address(text: str, name: str) -> None:
    if text:
        parse_address(text, name)


def _sources(pairs: tuple[tuple[int, int], ...]) -> bool:
    return isinstance(pairs, tuple | list) and all(
        isinstance(p, tuple | list) and len(p) == 2 and all(is_number(x) and 1 <= x <= 255 for x in p)
        for p in pairs)


def _params_problem(params: tuple[tuple[str, float], ...]) -> str | None:
    """Why planner.params are no NAME = number table of known parameters (None: they are one)."""
    if not all(isinstance(item, tuple) and len(item) == 2 for item in params):
        return "must be a table of NAME = number, e.g. params = { A = 50.0, C = 40.0 }"
    unknown = [k for k, _ in params if k not in all_param_names()]
    return f"names {unknown[0]!r}, which is not a parameter; known: {all_param_names()}" if unknown else None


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


def _peers(names: tuple[str, ...]) -> bool:
    return all(_is_name(p) and "*" not in p for p in names) and len(set(names)) == len(names)


@dataclass(frozen=True, slots=True)
class MavlinkConfig(Checked):
    WHERE = "mavlink"
    RULES = (Rule("autopilot_address", lambda m: not m.autopilot_address or m.url.startswith(("udpin:", "udp:")),
                  "is for udpin: URLs only (mavlink.url={url!r} has one peer already)"),)

    url: str = checked("udpin:127.0.0.1:14540", parse=lambda url, _: parse_url(url))
    system_id: int = bounded(1, 1, 255)
    component_id: int = bounded(196, 1, 255)  # MAV_COMP_ID_OBSTACLE_AVOIDANCE (191: ONBOARD_COMPUTER)
    autopilot_system: int = bounded(1, 1, 255)
    autopilot_component: int = bounded(1, 1, 255)    # the autopilot's own component, usually 1
    heartbeat_hz: float = bounded(1.0, 0.1, 500, unit="Hz")
    state_hz: float = bounded(50.0, 0.1, 500, unit="Hz")
    scan_hz: float = bounded(20.0, 0.1, 500, unit="Hz")
    # MAVLink 2 signing: a 32-byte key (raw or hex); "" = unsigned
    signing_key_file: str = checked("", parse=_signing_key)
    # udpin: talk only to HOST:PORT ("" = learn it from the first HEARTBEAT)
    autopilot_address: str = checked("", parse=_autopilot_address)
    # besides the autopilot, who may send range messages (DISTANCE_SENSOR, OBSTACLE_DISTANCE[_3D]):
    # None = the companion's own system_id with MAV_COMP_ID_PERIPHERAL (158) and OBSTACLE_AVOIDANCE (196),
    # where depth-camera and lidar drivers send from; TOML: sensor_sources = [[1, 158], [1, 196]]
    sensor_sources: tuple[tuple[int, int], ...] | None = checked(
        None, _sources, "must be [system, component] pairs, each 1-255", optional=True)

    def range_sources(self) -> frozenset[tuple[int, int]]:
        """The (system, component) pairs whose range messages are read, the autopilot's own aside."""
        if self.sensor_sources is None:
            return frozenset({(self.system_id, 158), (self.system_id, 196)})
        return frozenset(self.sensor_sources)


@dataclass(frozen=True, slots=True)
class PlannerConfig(Checked):
    WHERE = "planner"
    RULES = (Rule("grid", lambda p: not p.grid or p.name == "gnn", "is a gnn setting"),)

    # auto: apf-cc on planar range data, apf-cc-3d once 3-D data is heard
    name: str = one_of(AUTO, planner_choices)
    preset: str = ""
    params: tuple[tuple[str, float], ...] = checked((), problem=_params_problem)
    setpoint_mode: str = one_of("cruise", SETPOINT_MODES)
    # gnn: the trained model file ("" -> models/gnn-72x36.pt)
    model: str = checked("", lambda m: not m or Path(m).is_file(), "is not a file")
    # gnn: the DVZ grid the model must have ("" -> 72x36), e.g. "360x180"
    grid: str = checked("", parse=lambda g, _: parse_grid(g) if g else None)


@dataclass(frozen=True, slots=True)
class EngageConfig(Checked):
    WHERE = "engage"

    auto: bool = False                   # SITL/bench: arm, take off, stream, switch mode ourselves
    takeoff_alt_m: float = bounded(1.0, 0.2, 50, unit="m")    # above home
    # after this long climbing, a climb that has stopped short is done
    climb_timeout_s: float = bounded(10.0, 1, 300, unit="s")


@dataclass(frozen=True, slots=True)
class FailsafeConfig(Checked):
    WHERE = "failsafe"

    # (a failsafe cannot be switched off by a huge timeout)
    state_timeout_s: float = bounded(0.3, 0, 60, unit="s", lo_open=True)
    range_timeout_s: float = bounded(0.5, 0, 60, unit="s", lo_open=True)
    # > 0: on stale range data cap speed instead of holding
    range_speed_cap_mps: float = bounded(0.0, 0, 20, unit="m/s")
    link_timeout_s: float = bounded(1.5, 0, 60, unit="s", lo_open=True)
    # no range data ever heard (no rangefinder, or ArduPilot reporting no healthy proximity sensor): refuse to
    # engage and hold, saying so; false flies a vehicle without one (the planner then sees no obstacles)
    require_range_source: bool = True


@dataclass(frozen=True, slots=True)
class LogConfig(Checked):
    WHERE = "log"

    path: str = checked("out/flight.jsonl", problem=_log_path_problem)
    max_bytes: int = bounded(50_000_000, 10_000, 10**15, unit="bytes")
    backups: int = bounded(3, 0, 1000)
    mcap: bool = False          # also write the flight for Foxglove beside it (PATH with .mcap; the review extra)
    foxglove_port: int = bounded(0, 0, 65535)      # > 0: serve the flight live to Foxglove on this port
    # ... bound here (loopback: a tunnel or your own address)
    foxglove_host: str = checked("127.0.0.1", _is_ip, "must be an IP address to bind the live view to, e.g. 127.0.0.1")


@dataclass(frozen=True, slots=True)
class FleetConfig(Checked):
    """Sharing state and intent with the other vehicles of a fleet over Zenoh ([telemetry] carries it).

    On, the service publishes its position, chosen velocity and hull every tick on companion/<vehicle>/state
    and plans around every other vehicle's (companion.service.peers, companion.planning.reciprocal: each
    takes its half of an avoidance). A peer silent for peer_timeout_s is left to the rangefinders."""

    WHERE = "fleet"

    enabled: bool = False
    peer_timeout_s: float = like(ReciprocalConfig, "peer_timeout_s")
    # added to a peer's radius (the best of 0-0.3 m in the fleet harness)
    margin_m: float = like(ReciprocalConfig, "margin_m")
    # the part of an avoidance a yielding peer is expected to take
    peer_share: float = like(ReciprocalConfig, "peer_share")
    # a sensed obstacle this near a fresh peer's hull is that peer
    match_m: float = bounded(0.3, 0, 5, unit="m")
    # the cruise speed while sharing, where the top-level cruise_speed_mps is 0 (the airframe's): 1.2 m/s was
    # the best of 1.0/1.2/1.5 over the fleet scenarios (docs/fleet.md); the fleet harness flies it too
    cruise_speed_mps: float = bounded(1.2, 0, 20, unit="m/s", lo_open=True)
    # where this vehicle's local frame (its autopilot's origin, usually home) lies in the fleet's shared ENU
    # frame: states are shared in that frame. 0 where every vehicle has one frame (motion capture); the SITL
    # fleet sets each vehicle's spawn point (the bridge's local frames start at each vehicle's home)
    origin_m: tuple[float, float, float] = vector((0.0, 0.0, 0.0), 3, -1e5, 1e5, unit="m")
    # the fleet's other vehicles by name, where they are known up front (a SITL fleet): in lockstep the service
    # answers its first state only once each one's Zenoh session is up, and every tick waits for each one's
    # state of the tick before (companion.service.peers: the same flight every run). Others are heard as they come
    peers: tuple[str, ...] = checked((), _peers, "must be distinct vehicle names without '/' or '*'")

    def reciprocal(self) -> ReciprocalConfig:
        return ReciprocalConfig(self.peer_timeout_s, margin_m=self.margin_m, peer_share=self.peer_share)


@dataclass(frozen=True, slots=True)
class ServiceConfig(Checked):
    PREFIX = "service config: "
    RULES = (
        Rule("goal_m", problem=lambda c: None if c.goal_m is None else goal_problem(c, c.goal_m)),
        Rule("goal_release_m", lambda c: c.goal_release_m > c.goal_tolerance_m,
             "must be above goal_tolerance_m={goal_tolerance_m:g}"),
        Rule("mavlink.sensor_sources", lambda c: not c.perception.depth.forward_to_autopilot
             or (c.mavlink.system_id, c.mavlink.component_id) not in {tuple(p) for p in c.mavlink.sensor_sources or ()},
             "holds the service's own id, which perception.depth.forward_to_autopilot sends the camera's "
             "OBSTACLE_DISTANCE from: it would hear itself"),
        Rule("fleet.peers", lambda c: c.vehicle not in c.fleet.peers, "must not name this vehicle ({vehicle!r})"),
        Rule("fleet.enabled", lambda c: not c.fleet.enabled or c.telemetry.enabled,
             "needs telemetry.enabled = true (the fleet's states travel on Zenoh)"),
        Rule("perception.depth.enabled", lambda c: not c.perception.depth.enabled or c.telemetry.enabled,
             "needs telemetry.enabled = true (the camera's images travel on Zenoh)"),
    )

    vehicle: str = checked("sim", _is_name, "must be a name without '/'")
    rate_hz: float = bounded(50.0, 1, 240, unit="Hz")
    lockstep: bool = False               # SITL: tick on each state message, stamp setpoints with its time
    # lockstep only: poll this long before the event loop blocks (core/spin.py)
    lockstep_spin_ms: float = bounded(1.0, 0, 50, unit="ms")
    goal_m: tuple[float, float, float] | None = None
    # goal_m's frame: x, y in the autopilot's local frame (east, north of its origin) and z the height above
    # home ("home"), or z in the local frame as the estimator has it ("local"); Zenoh goals likewise
    goal_frame: str = one_of("home", GOAL_FRAMES)
    # no goal (config, CLI or Zenoh) lower than this above home is flown
    min_altitude_m: float = bounded(0.5, 0, 100, unit="m")
    # arrived within this of the goal (PX4 and ArduCopter hold no tighter)...
    goal_tolerance_m: float = bounded(0.3, 0, 10, unit="m", lo_open=True)
    arrive_speed_mps: float = bounded(0.3, 0, 10, unit="m/s", lo_open=True)  # ... and no faster than this
    # once arrived, the goal is held until the vehicle is pushed this far
    goal_release_m: float = bounded(1.0, 0, 100, unit="m", lo_open=True)
    # braking deceleration and default cruise speed (companion/vehicle/airframes)
    airframe: str = checked("ardrone2-indoor", parse=lambda name, _: load_airframe(name))
    cruise_speed_mps: float = bounded(0.0, 0, 30, unit="m/s")  # 0: the airframe's cruise_speed_mps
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

    def range_sources(self) -> frozenset[tuple[int, int]]:
        """mavlink.range_sources(), less the service's own (system_id, component_id) while it forwards its depth
        camera to the autopilot (companion.service.forward): it must not hear its own OBSTACLE_DISTANCE."""
        m = self.mavlink
        own = {(m.system_id, m.component_id)} if self.perception.depth.forward_to_autopilot else set()
        return m.range_sources() - own


def goal_problem(cfg: ServiceConfig, goal_m: tuple[float, float, float] | list[float]) -> str | None:
    """Why a goal (x, y, z in cfg.goal_frame) would not be flown, None when it would: not 3 finite numbers (a
    bool is none), below min_altitude_m above home (with goal_frame "local" home's height is not known up
    front, so the check waits for the flight), farther than telemetry.goal_max_dist_m from the local origin, or
    outside telemetry.goal_box_m. The config, the command line and Zenoh are held to it alike."""
    if len(goal_m) != 3 or not all(is_number(v) and math.isfinite(v) for v in goal_m):
        return "must be 3 finite numbers (ENU, m)"
    x, y, z = (float(v) for v in goal_m)
    if cfg.goal_frame == "home" and z < cfg.min_altitude_m:
        return f"is {z:g} m above home, below min_altitude_m={cfg.min_altitude_m:g}"
    return bounds_problem(cfg.telemetry, x, y, z)


def check_for_run(cfg: ServiceConfig) -> None:
    """What `companion run` checks as it starts beyond validate(), for `--check`: the signing key read as the
    link reads it (a key file others can read is warned about), the Zenoh config file parsed as the session
    parses it, a serial device's presence and access. Raises ConfigError naming the field."""
    m = cfg.mavlink
    try:
        device, baud = parse_url(m.url)
        if baud is not None:               # a serial device: it must be there and ours to open, as at start
            why = _device_problem(device)
            if why:
                raise ValueError(f"mavlink.url={m.url!r}: {device} {why}")
        if m.signing_key_file:
            load_key(m.signing_key_file, "mavlink.signing_key_file", warn=True)
        if cfg.telemetry.zenoh_config_file:
            session_config(cfg.telemetry)
        if cfg.log.mcap or cfg.log.foxglove_port:
            require("log.mcap and log.foxglove_port", "review")
        if cfg.perception.depth.enabled:
            require("perception.depth", "ros2")
    except ValueError as e:
        raise ConfigError(f"service config: {e}") from None


def _sensor_sources(raw: Any, where: str) -> tuple[tuple[int, int], ...]:
    """[[system, component], ...] from TOML as pairs of ints (ranges are checked by validate)."""
    ok = isinstance(raw, list) and all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in p)
        for p in raw)
    if not ok:
        raise ConfigError(f"{where}: mavlink.sensor_sources={raw!r} must be a list of [system, component] "
                          "integer pairs, e.g. [[1, 158], [1, 196]]")
    return tuple((int(p[0]), int(p[1])) for p in raw)


def _device_problem(device: str) -> str | None:
    """Why the serial device could not be opened by this user (None: it can)."""
    if not os.path.exists(device):
        return "does not exist (is the flight controller plugged in, the UART enabled?)"
    if not os.access(device, os.R_OK | os.W_OK):
        return "is not readable and writable by this user (add it to the dialout group)"
    return None


def load_service_config(path: str | Path | None, **overrides: Any) -> ServiceConfig:
    """Config from TOML (or defaults) with CLI overrides (None values are ignored)."""
    data: dict[str, Any] = {}
    where = "defaults"
    if path is not None:
        where = str(path)
        try:
            data = read_toml(path, ConfigError, "config file")
        except UnicodeDecodeError as e:           # a binary file: not text, let alone TOML
            raise ConfigError(f"{path}: not a TOML text file ({e.reason} at byte {e.start})") from None
        except OSError as e:                      # a directory, a file we may not read
            raise ConfigError(f"config file {path}: {e.strerror or e}") from None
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
        if not (isinstance(g, list) and len(g) == 3 and all(is_number(v) for v in g)):
            raise ConfigError(f"{where}: goal_m={g!r} must be [x, y, z] (ENU, m)")
        kw["goal_m"] = (float(g[0]), float(g[1]), float(g[2]))
    table = data.get("mavlink", {})
    sources = table.pop("sensor_sources", None) if isinstance(table, dict) else None
    tel = data.get("telemetry", {})
    box = tel.pop("goal_box_m", None) if isinstance(tel, dict) else None
    perc = data.get("perception", {})
    depth = perc.pop("depth", None) if isinstance(perc, dict) else None
    for name, cls in sections.items():
        kw[name] = dataclass_from_table(data.get(name, {}), cls, where, name, ConfigError)
    if sources is not None:
        kw["mavlink"] = replace(kw["mavlink"], sensor_sources=_sensor_sources(sources, where))
    if depth is not None:
        kw["perception"] = replace(kw["perception"], depth=dataclass_from_table(
            depth, DepthInputConfig, where, "perception.depth", ConfigError))
    if box is not None:
        try:
            kw["telemetry"] = replace(kw["telemetry"], goal_box_m=box_from_toml(box, where))
        except ValueError as e:
            raise ConfigError(str(e)) from None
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
