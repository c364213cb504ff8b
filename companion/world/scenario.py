"""Scenarios as data: TOML files in companion/world/scenarios/, read by the fast harness and by hil_bridge.

A file gives start, goal, limits and a list of [[obstacle]] tables, or names a generator
(`generator = "random-dense"`) whose [random] table parameterises a seeded random world.
Fleet scenarios (several vehicles in one world, `companion fleet`) live in scenarios/fleet/: instead of
start and goal they list `[[vehicle]]` tables (name, start_m, goal_m); obstacles are optional. A
`circle-swap-N` for any N is also generated (`circle_swap`). Every field is validated with a message
naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.state import FloatArray
from companion.core.tomlio import read_toml
from companion.world.random_worlds import dense_obstacles
from companion.world.shapes import Motion, Shape, World, WorldObstacle


class ScenarioError(ValueError):
    """A scenario is unknown or its file is malformed; the message names the field."""


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    dims: int
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    obstacles: tuple[WorldObstacle, ...]
    max_time_s: float = 120.0
    goal_tolerance_m: float = 0.1
    seed: int | None = None
    thesis: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def world(self) -> World:
        return World(list(self.obstacles))

    @property
    def start(self) -> FloatArray:
        return np.array(self.start_m, dtype=np.float64)

    @property
    def goal(self) -> FloatArray:
        return np.array(self.goal_m, dtype=np.float64)


def _scenario_dir() -> Path:
    return Path(str(resources.files("companion.world").joinpath("scenarios")))


def _fleet_dir() -> Path:
    return _scenario_dir() / "fleet"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in _scenario_dir().glob("*.toml"))


def _vec(d: dict[str, Any], key: str, where: str, n: int = 3) -> tuple[float, float, float]:
    if key not in d:
        raise ScenarioError(f"{where}: missing field {key!r}")
    v = d[key]
    if not (isinstance(v, list) and len(v) == n and all(isinstance(x, int | float) for x in v)):
        raise ScenarioError(f"{where}.{key} must be a list of {n} numbers, got {v!r}")
    if not all(math.isfinite(float(x)) for x in v):
        raise ScenarioError(f"{where}.{key} must be finite, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _pos(d: dict[str, Any], key: str, where: str) -> float:
    v = d.get(key)
    if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ScenarioError(f"{where}.{key} must be a positive number, got {v!r}")
    return float(v)


def _obstacle(d: dict[str, Any], where: str) -> WorldObstacle:
    shape_name = d.get("shape")
    try:
        shape = Shape(shape_name)
    except ValueError:
        raise ScenarioError(f"{where}.shape={shape_name!r} must be one of box, sphere, cylinder") from None
    centre = _vec(d, "centre_m", where)
    if shape is Shape.BOX:
        size = _vec(d, "size_m", where)
        if min(size) <= 0:
            raise ScenarioError(f"{where}.size_m must be positive, got {list(size)}")
        half = (size[0] / 2, size[1] / 2, size[2] / 2)
    elif shape is Shape.SPHERE:
        r = _pos(d, "radius_m", where)
        half = (r, r, r)
    else:
        r = _pos(d, "radius_m", where)
        h = _pos(d, "height_m", where)
        half = (r, r, h / 2)
    m = d.get("motion", {"kind": "static"})
    if not isinstance(m, dict):
        raise ScenarioError(f"{where}.motion must be a table")
    motion = Motion(
        kind=str(m.get("kind", "static")),
        vel_mps=_vec(m, "vel_mps", f"{where}.motion") if "vel_mps" in m else (0.0, 0.0, 0.0),
        waypoints_m=tuple(_vec({"w": w}, "w", f"{where}.motion.waypoints_m") for w in m.get("waypoints_m", [])),
        speed_mps=float(m.get("speed_mps", 0.0)),
    )
    try:
        motion.validate(f"{where}.motion")
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    return WorldObstacle(shape, (centre[0], centre[1], centre[2]), half, motion, str(d.get("name", "")))


def parse_scenario(data: dict[str, Any], where: str, seed: int | None = None) -> Scenario:
    """Build a Scenario from parsed TOML; `seed` feeds a generator (ignored by fixed scenarios)."""
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{where}: field 'name' must be a non-empty string")
    dims = data.get("dims", 2)
    if dims not in (2, 3):
        raise ScenarioError(f"{where}.dims must be 2 or 3, got {dims!r}")
    start = _vec(data, "start_m", where)
    goal = _vec(data, "goal_m", where)
    max_time = _pos(data, "max_time_s", where) if "max_time_s" in data else 120.0
    tol = _pos(data, "goal_tolerance_m", where) if "goal_tolerance_m" in data else 0.1
    common: dict[str, Any] = {"name": name, "description": str(data.get("description", "")), "dims": int(dims),
                              "max_time_s": max_time, "goal_tolerance_m": tol, "thesis": str(data.get("thesis", ""))}
    gen = data.get("generator")
    if gen is not None:
        if gen != "random-dense":
            raise ScenarioError(f"{where}.generator={gen!r}: the only generator is 'random-dense'")
        rnd = data.get("random", {})
        if not isinstance(rnd, dict):
            raise ScenarioError(f"{where}.random must be a table")
        use_seed = int(data.get("seed", 0)) if seed is None else int(seed)
        try:
            generated = dense_obstacles(rnd, start, goal, use_seed, f"{where}.random")
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        return Scenario(start_m=start, goal_m=goal, obstacles=tuple(generated), seed=use_seed,
                        extra={"random": rnd}, **common)
    raw = data.get("obstacle", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.obstacle must be an array of tables ([[obstacle]])")
    obstacles = tuple(_obstacle(o, f"{where}.obstacle[{i}]") for i, o in enumerate(raw))
    return Scenario(start_m=start, goal_m=goal, obstacles=obstacles, seed=None, **common)


def load_scenario(name_or_path: str, seed: int | None = None) -> Scenario:
    """Load a shipped scenario by name, or any scenario file by path."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" and path.exists()):
        path = _scenario_dir() / f"{name_or_path}.toml"
        if not path.exists():
            if name_or_path in fleet_names() or _circle_n(name_or_path) is not None:
                raise ScenarioError(f"{name_or_path!r} is a fleet scenario (several vehicles): fly it with "
                                    "`companion fleet --scenario " + name_or_path + "`")
            raise ScenarioError(f"unknown scenario {name_or_path!r}; known: {scenario_names()}")
    data = read_toml(path, ScenarioError, "scenario file")
    if "vehicle" in data:
        raise ScenarioError(f"{path.name} lists [[vehicle]] tables: a fleet scenario, for `companion fleet`")
    return parse_scenario(data, path.name, seed)


# --- fleets: several vehicles in one world -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """One vehicle of a fleet scenario: its name, start and goal (ENU, m)."""

    name: str
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FleetScenario:
    """Several vehicles in one world: each flies from its start to its goal among the static obstacles
    (and the other vehicles)."""

    name: str
    description: str
    dims: int
    vehicles: tuple[VehicleSpec, ...]
    obstacles: tuple[WorldObstacle, ...] = ()
    max_time_s: float = 60.0
    goal_tolerance_m: float = 0.1

    def world(self) -> World:
        return World(list(self.obstacles))

    @property
    def starts_m(self) -> FloatArray:
        """(N, 3) start positions."""
        return np.array([v.start_m for v in self.vehicles], dtype=np.float64).reshape(-1, 3)

    @property
    def goals_m(self) -> FloatArray:
        """(N, 3) goals."""
        return np.array([v.goal_m for v in self.vehicles], dtype=np.float64).reshape(-1, 3)


MIN_START_SPACING_M = 0.5     # vehicles closer than this at the start (or at their goals) would collide there


def _check_spacing(points: FloatArray, names: list[str], what: str, where: str) -> None:
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1) + np.eye(len(points)) * 1e9
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    if d[i, j] < MIN_START_SPACING_M:
        raise ScenarioError(f"{where}.vehicle: {names[i]!r} and {names[j]!r} {what} {d[i, j]:.2f} m apart "
                            f"(at least {MIN_START_SPACING_M} m)")


def parse_fleet(data: dict[str, Any], where: str) -> FleetScenario:
    """Build a FleetScenario from parsed TOML: name, [[vehicle]] (name, start_m, goal_m), optional
    [[obstacle]], dims, max_time_s, goal_tolerance_m."""
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{where}: field 'name' must be a non-empty string")
    dims = data.get("dims", 2)
    if dims not in (2, 3):
        raise ScenarioError(f"{where}.dims must be 2 or 3, got {dims!r}")
    for single in ("start_m", "goal_m", "generator"):
        if single in data:
            raise ScenarioError(f"{where}.{single}: a fleet scenario gives each [[vehicle]] its own start_m and "
                                "goal_m, and has no generator")
    raw_v = data.get("vehicle")
    if not isinstance(raw_v, list) or not raw_v:
        raise ScenarioError(f"{where}.vehicle must be a non-empty array of tables ([[vehicle]])")
    vehicles: list[VehicleSpec] = []
    for i, v in enumerate(raw_v):
        w = f"{where}.vehicle[{i}]"
        if not isinstance(v, dict):
            raise ScenarioError(f"{w} must be a table")
        unknown = sorted(set(v) - {"name", "start_m", "goal_m"})
        if unknown:
            raise ScenarioError(f"{w}: unknown field {unknown[0]!r} (known: name, start_m, goal_m)")
        vname = v.get("name")
        if not isinstance(vname, str) or not vname:
            raise ScenarioError(f"{w}.name must be a non-empty string, got {vname!r}")
        vehicles.append(VehicleSpec(vname, _vec(v, "start_m", w), _vec(v, "goal_m", w)))
    names = [v.name for v in vehicles]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError(f"{where}.vehicle: name {dup[0]!r} is used twice")
    raw = data.get("obstacle", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.obstacle must be an array of tables ([[obstacle]])")
    obstacles = tuple(_obstacle(o, f"{where}.obstacle[{i}]") for i, o in enumerate(raw))
    sc = FleetScenario(name=name, description=str(data.get("description", "")), dims=int(dims),
                       vehicles=tuple(vehicles), obstacles=obstacles,
                       max_time_s=_pos(data, "max_time_s", where) if "max_time_s" in data else 60.0,
                       goal_tolerance_m=_pos(data, "goal_tolerance_m", where) if "goal_tolerance_m" in data else 0.1)
    if len(vehicles) > 1:
        _check_spacing(sc.starts_m, names, "start", where)
        _check_spacing(sc.goals_m, names, "have goals", where)
    return sc


def circle_swap(n: int, radius_m: float = 3.0, altitude_m: float = 1.0, max_time_s: float = 60.0) -> FleetScenario:
    """circle-swap-N: n vehicles evenly on a circle (the first on +x), each flying to its antipodal point."""
    if not (isinstance(n, int) and n >= 1):
        raise ScenarioError(f"circle-swap: the vehicle count must be a positive integer, got {n!r}")
    ang = 2.0 * math.pi * np.arange(n) / n
    xy = radius_m * np.column_stack([np.cos(ang), np.sin(ang)])

    def at(p: FloatArray) -> tuple[float, float, float]:
        return (round(float(p[0]), 6) + 0.0, round(float(p[1]), 6) + 0.0, float(altitude_m))

    vehicles = tuple(VehicleSpec(f"v{i}", at(xy[i]), at(-xy[i])) for i in range(n))
    data = {"name": f"circle-swap-{n}", "vehicle": [{"name": v.name, "start_m": list(v.start_m),
                                                     "goal_m": list(v.goal_m)} for v in vehicles],
            "description": f"{n} vehicles evenly on a {radius_m:g} m circle at {altitude_m:g} m fly to the "
                           "antipodal point", "max_time_s": max_time_s}
    return parse_fleet(data, f"circle-swap-{n}")


def _circle_n(name: str) -> int | None:
    head, _, tail = name.rpartition("-")
    return int(tail) if head == "circle-swap" and tail.isdigit() and int(tail) >= 1 else None


def fleet_names() -> list[str]:
    return sorted(p.stem for p in _fleet_dir().glob("*.toml"))


def load_fleet(name_or_path: str) -> FleetScenario:
    """Load a shipped fleet scenario by name, any fleet file by path, or generate circle-swap-N for any N."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" and path.exists()):
        path = _fleet_dir() / f"{name_or_path}.toml"
        if not path.exists():
            n = _circle_n(name_or_path)
            if n is not None:
                return circle_swap(n)
            hint = (" (a single-vehicle scenario: `companion evaluate`)" if name_or_path in scenario_names() else "")
            raise ScenarioError(f"unknown fleet scenario {name_or_path!r}{hint}; known: {fleet_names()} "
                                "and circle-swap-N for any N")
    return parse_fleet(read_toml(path, ScenarioError, "fleet scenario file"), path.name)


def jittered(scenario: FleetScenario, seed: int, jitter_m: float = 0.05) -> FleetScenario:
    """The fleet with each start moved horizontally by up to jitter_m (seeded): off its exact symmetry."""
    rng = np.random.default_rng(seed)
    shift = rng.uniform(-jitter_m, jitter_m, size=(len(scenario.vehicles), 2))
    vehicles = tuple(VehicleSpec(v.name, (v.start_m[0] + float(d[0]), v.start_m[1] + float(d[1]), v.start_m[2]),
                                 v.goal_m) for v, d in zip(scenario.vehicles, shift, strict=True))
    return FleetScenario(scenario.name, scenario.description, scenario.dims, vehicles, scenario.obstacles,
                         scenario.max_time_s, scenario.goal_tolerance_m)


def is_fleet(name_or_path: str) -> bool:
    """Whether a name or file is a fleet scenario (it lists [[vehicle]] tables) rather than a single-vehicle one."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        return "vehicle" in read_toml(path, ScenarioError, "scenario file")
    return name_or_path in fleet_names() or (_circle_n(name_or_path) is not None
                                             and name_or_path not in scenario_names())
