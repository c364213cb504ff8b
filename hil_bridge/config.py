"""The bridge's one config model: frozen dataclasses from one TOML file, CLI flags on top, every field checked."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.core.errors import ConfigError as ConfigError
from companion.core.fields import Checked, Rule, also, bounded, checked, like, one_of
from companion.core.signing import load_key
from companion.core.tomlio import dataclass_from_table, read_toml
from companion.vehicle.estimator import EstimatorConfig
from companion.vehicle.profile import AutopilotProfile, ProfileError, load_profile
from hil_bridge.depth import DepthConfig
from hil_bridge.mavlink_link import LinkConfig
from hil_bridge.sensors import SensorConfig
from hil_bridge.zenoh_pub import ZenohConfig

DEFAULT_LINKS = (
    LinkConfig("offboard", local_port=14580, remote_port=14540, lockstep_client=True),
    LinkConfig("gcs", local_port=18570, remote_port=14550, profile="gcs"),
)
ESTIMATOR_CHOICES = ("profile", "on", "off")
SPAWNS = ("ground", "start")
MOTION_STARTS = ("start", "offboard")


def _signing_key(path: str, name: str) -> None:
    if path:
        load_key(path, name, warn=False)


def _links_problem(links: tuple[LinkConfig, ...]) -> str | None:
    """Why the links cannot be flown (None: they can): none at all, or two on one local port."""
    if not links:
        return "needs at least one [[link]] (the offboard API's)"
    ports = [lk.local_port for lk in links]
    return f"bind the same local port twice: {ports}" if len(set(ports)) != len(ports) else None


@dataclass(frozen=True, slots=True)
class AutopilotConfig(Checked):
    """[autopilot]: the profile the emulated autopilot flies (companion/vehicle/profiles: px4, ardupilot,
    ardrone, or a profile file's path) and its estimate's error (companion.vehicle.estimator): `estimator`
    "profile" errs as the profile says (px4, ardupilot: yes; ardrone: the truth), "on" or "off" either way."""

    WHERE = "autopilot"
    PREFIX = "bridge config: "

    profile: str = also(checked("px4", lambda p: isinstance(p, str) and bool(p), "must name a profile"),
                        parse=lambda p, _: load_profile(p))
    estimator: str = one_of("profile", ESTIMATOR_CHOICES)
    drift_m: float = like(EstimatorConfig, "drift_m")
    drift_z_m: float = like(EstimatorConfig, "drift_z_m")
    drift_tau_s: float = like(EstimatorConfig, "drift_tau_s")
    drift_smooth_s: float = like(EstimatorConfig, "drift_smooth_s")
    drift_max_m: float = like(EstimatorConfig, "drift_max_m")
    noise_m: float = like(EstimatorConfig, "noise_m")
    noise_mps: float = like(EstimatorConfig, "noise_mps")

    def load(self) -> AutopilotProfile:
        """The profile; an unknown name or a bad file is a ConfigError naming autopilot.profile."""
        try:
            return load_profile(self.profile)
        except ProfileError as e:
            raise ConfigError(f"bridge config: autopilot.profile={self.profile!r}: {e}") from None

    def estimator_config(self, profile: AutopilotProfile) -> EstimatorConfig | None:
        """The estimate's error for this profile; None: the autopilot flies the truth."""
        on = profile.estimator if self.estimator == "profile" else self.estimator == "on"
        cfg = self._errors()
        return cfg if on and not cfg.is_truth else None

    def _errors(self) -> EstimatorConfig:
        return EstimatorConfig(self.drift_m, self.drift_z_m, self.drift_tau_s, self.drift_smooth_s, self.drift_max_m,
                               self.noise_m, self.noise_mps)


@dataclass(frozen=True, slots=True)
class BridgeConfig(Checked):
    PREFIX = "bridge config: "
    RULES = (Rule("depth.enabled", lambda c: not c.depth.enabled or c.zenoh.enabled,
                  "publishes on Zenoh: it needs zenoh.enabled = true"),)

    scenario: str = "single-static"
    seed: int | None = None
    airframe: str = "ardrone2-indoor"
    physics_hz: float = bounded(240.0, 50, 2000, unit="Hz")
    lockstep: bool = False
    # lockstep: poll the sockets this long before blocking (core/spin.py); 0 blocks
    lockstep_spin_ms: float = bounded(2.0, 0, 50, unit="ms")
    speed: float = bounded(1.0, 0, 1e6, lo_open=True)   # outside lockstep: simulated seconds per wall second
    gui: bool = False
    spawn: str = one_of("ground", SPAWNS)       # ground: below the scenario start; start: hovering at it
    # when scripted obstacles start moving: "start" or "offboard" (first entry)
    motion_start: str = one_of("start", MOTION_STARTS)
    ground_truth: str | None = "out/ground_truth.csv"
    # written out every N rows (12: 50 ms at 240 Hz) and at exit; 1: every row
    ground_truth_flush_rows: int = bounded(12, 1, 100_000)
    # at this size the CSV becomes FILE.1 (the one before is dropped) and restarts
    ground_truth_max_mb: float = bounded(50.0, 0.001, 1e6, unit="MB")
    duration_s: float | None = bounded(None, 0, math.inf, unit="s", lo_open=True, optional=True)
    home_lat_deg: float = bounded(47.397742, -90, 90, unit="deg")
    home_lon_deg: float = bounded(8.545594, -180, 180, unit="deg")
    home_alt_m: float = bounded(488.0, -500, 10_000, unit="m")
    links: tuple[LinkConfig, ...] = checked(DEFAULT_LINKS, problem=_links_problem)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    params: tuple[tuple[str, float], ...] = ()
    # MAVLink 2 signing for every link that names no key of its own
    signing_key_file: str = checked("", parse=_signing_key)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)

    def __post_init__(self) -> None:
        if self.signing_key_file and isinstance(self.signing_key_file, str):
            object.__setattr__(self, "links", tuple(lk if lk.signing_key_file else
                                                    replace(lk, signing_key_file=self.signing_key_file)
                                                    for lk in self.links))


def load_config(path: str | Path | None, **overrides: Any) -> BridgeConfig:
    """Config from a TOML file (or defaults), then keyword overrides from the command line."""
    data: dict[str, Any] = {}
    where = "defaults"
    if path is not None:
        where = str(path)
        data = read_toml(path, ConfigError, "bridge config file")
    tables = {"link", "sensors", "params", "zenoh", "autopilot", "depth"}
    top = {f.name for f in fields(BridgeConfig)} - {"links", "sensors", "params", "zenoh", "autopilot", "depth"}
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
    for name, cls in (("sensors", SensorConfig), ("zenoh", ZenohConfig), ("autopilot", AutopilotConfig),
                      ("depth", DepthConfig)):
        kw[name] = dataclass_from_table(data.get(name, {}), cls, where, name, ConfigError)
    params = data.get("params", {})
    if not isinstance(params, dict) or not all(isinstance(v, int | float) for v in params.values()):
        raise ConfigError(f"{where}: [params] must map names to numbers")
    kw["params"] = tuple((k, float(v)) for k, v in params.items())
    profile = overrides.pop("autopilot_profile", None)        # the command line's --autopilot-profile
    if profile is not None:
        kw["autopilot"] = replace(kw["autopilot"], profile=profile)
    if overrides.pop("depth_camera", None):                  # --depth-camera: the camera, and Zenoh it needs
        kw["depth"] = replace(kw["depth"], enabled=True)
        kw["zenoh"] = replace(kw["zenoh"], enabled=True)
    depth_hz = overrides.pop("depth_hz", None)
    if depth_hz is not None:
        kw["depth"] = replace(kw["depth"], rate_hz=depth_hz)
    kw.update({k: v for k, v in overrides.items() if v is not None})
    try:
        cfg = BridgeConfig(**kw)
    except TypeError as e:
        raise ConfigError(f"{where}: {e}") from None
    return cfg.validate()
