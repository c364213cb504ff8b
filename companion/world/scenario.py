"""Scenarios as data: TOML files in companion/world/scenarios/, read by the fast harness and by hil_bridge.

A file gives start, goal, limits and a list of [[obstacle]] tables, or names a generator
(`generator = "random-dense"`) whose [random] table parameterises a seeded random world.
Every field is validated with a message naming the file and the field.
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
        motion.validate(where)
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
            raise ScenarioError(f"unknown scenario {name_or_path!r}; known: {scenario_names()}")
    return parse_scenario(read_toml(path, ScenarioError, "scenario file"), path.name, seed)
