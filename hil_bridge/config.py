"""The bridge's one config model: frozen dataclasses from one TOML file, CLI flags on top, every field checked."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.core.signing import load_key
from companion.core.tomlio import dataclass_from_table, read_toml
from hil_bridge.mavlink_link import LinkConfig
from hil_bridge.sensors import SensorConfig
from hil_bridge.zenoh_pub import ZenohConfig

DEFAULT_LINKS = (
    LinkConfig("offboard", local_port=14580, remote_port=14540, lockstep_client=True),
    LinkConfig("gcs", local_port=18570, remote_port=14550, profile="gcs"),
)


class ConfigError(ValueError):
    """A bridge config value is wrong; the message names the field."""


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    scenario: str = "single-static"
    seed: int | None = None
    airframe: str = "ardrone2-indoor"
    physics_hz: float = 240.0
    lockstep: bool = False
    lockstep_spin_ms: float = 2.0    # lockstep: poll the sockets this long before blocking (core/spin.py); 0 blocks
    speed: float = 1.0
    gui: bool = False
    spawn: str = "ground"            # ground: below the scenario start; start: hovering at it
    motion_start: str = "start"      # when scripted obstacles start moving: "start" or "offboard" (first entry)
    ground_truth: str | None = "out/ground_truth.csv"
    ground_truth_flush_rows: int = 12  # written out every N rows (12: 50 ms at 240 Hz) and at exit; 1: every row
    ground_truth_max_mb: float = 50.0  # at this size the CSV becomes FILE.1 (the one before is dropped) and restarts
    duration_s: float | None = None
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    links: tuple[LinkConfig, ...] = DEFAULT_LINKS
    sensors: SensorConfig = field(default_factory=SensorConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    params: tuple[tuple[str, float], ...] = ()
    signing_key_file: str = ""       # MAVLink 2 signing for every link that names no key of its own

    def __post_init__(self) -> None:
        if self.signing_key_file and isinstance(self.signing_key_file, str):
            object.__setattr__(self, "links", tuple(lk if lk.signing_key_file else
                                                    replace(lk, signing_key_file=self.signing_key_file)
                                                    for lk in self.links))

    def validate(self) -> BridgeConfig:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"bridge config: {name}={getattr(self, name)!r} {why}")

        if not (math.isfinite(self.physics_hz) and 50 <= self.physics_hz <= 2000):
            raise bad("physics_hz", "must be in [50, 2000]")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise bad("speed", "must be > 0")
        if not (math.isfinite(self.lockstep_spin_ms) and 0 <= self.lockstep_spin_ms <= 50):
            raise bad("lockstep_spin_ms", "must be in [0, 50] ms")
        if self.spawn not in ("ground", "start"):
            raise bad("spawn", "must be 'ground' or 'start'")
        if self.motion_start not in ("start", "offboard"):
            raise bad("motion_start", "must be 'start' or 'offboard'")
        if not 1 <= self.ground_truth_flush_rows <= 100_000:
            raise bad("ground_truth_flush_rows", "must be in [1, 100000]")
        if not (math.isfinite(self.ground_truth_max_mb) and 0.001 <= self.ground_truth_max_mb <= 1e6):
            raise bad("ground_truth_max_mb", "must be in [0.001, 1000000] MB")
        if self.duration_s is not None and not self.duration_s > 0:
            raise bad("duration_s", "must be > 0")
        if not -90 <= self.home_lat_deg <= 90:
            raise bad("home_lat_deg", "must be a latitude")
        if not -180 <= self.home_lon_deg <= 180:
            raise bad("home_lon_deg", "must be a longitude")
        if not (math.isfinite(self.home_alt_m) and -500 <= self.home_alt_m <= 10_000):
            raise bad("home_alt_m", "must be an altitude in [-500, 10000] m")
        if self.duration_s is not None and not math.isfinite(self.duration_s):
            raise bad("duration_s", "must be finite")
        if self.signing_key_file:
            try:
                load_key(self.signing_key_file, "bridge config: signing_key_file", warn=False)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        if not self.links:
            raise ConfigError("bridge config: at least one [[link]] is needed (the offboard API's)")
        ports = [lk.local_port for lk in self.links]
        if len(set(ports)) != len(ports):
            raise ConfigError(f"bridge config: links bind the same local port twice: {ports}")
        try:
            for lk in self.links:
                lk.validate()
                if lk.host != "127.0.0.1" and not lk.host:
                    raise ConfigError(f"bridge config: links.{lk.name}.host is empty")
            self.sensors.validate()
            self.zenoh.validate()
        except ValueError as e:
            raise ConfigError(f"bridge config: {e}") from None
        return self


def load_config(path: str | Path | None, **overrides: Any) -> BridgeConfig:
    """Config from a TOML file (or defaults), then keyword overrides from the command line."""
    data: dict[str, Any] = {}
    where = "defaults"
    if path is not None:
        where = str(path)
        data = read_toml(path, ConfigError, "bridge config file")
    tables = {"link", "sensors", "params", "zenoh"}
    top = {f.name for f in fields(BridgeConfig)} - {"links", "sensors", "params", "zenoh"}
    unknown = sorted(set(data) - top - tables)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(top | tables)}")
    kw: dict[str, Any] = {k: data[k] for k in top if k in data}
    base = BridgeConfig()
    optional = {"seed": int, "ground_truth": str, "duration_s": float}     # None by default
    for k, v in kw.items():           # TOML types: "yes" must never read as lockstep = true
        want = optional.get(k) or type(getattr(base, k))
        if want is float and isinstance(v, int) and not isinstance(v, bool):
            kw[k] = float(v)
        elif type(v) is not want:
            raise ConfigError(f"{where}: {k}={v!r} must be a {want.__name__}")
    if "link" in data:
        try:
            kw["links"] = tuple(LinkConfig(**lk) for lk in data["link"])
        except TypeError as e:
            raise ConfigError(f"{where}: [[link]]: {e}") from None
    for name, cls in (("sensors", SensorConfig), ("zenoh", ZenohConfig)):
        kw[name] = dataclass_from_table(data.get(name, {}), cls, where, name, ConfigError)
    params = data.get("params", {})
    if not isinstance(params, dict) or not all(isinstance(v, int | float) for v in params.values()):
        raise ConfigError(f"{where}: [params] must map names to numbers")
    kw["params"] = tuple((k, float(v)) for k, v in params.items())
    kw.update({k: v for k, v in overrides.items() if v is not None})
    try:
        cfg = BridgeConfig(**kw)
    except TypeError as e:
        raise ConfigError(f"{where}: {e}") from None
    return cfg.validate()
