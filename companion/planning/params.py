"""Planner parameters and the presets that name them (data in presets.toml).

Only A = k / eta and C shape the path (thesis, "Parameter determination"): the core scores
candidates by U / eta, so (k, eta) and (s k, s eta) choose the same point for every s > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from importlib import resources
from typing import Any

from companion.core.compat import tomllib
from companion.core.fields import Checked, bounded

PARAM_NAMES = ("k", "eta", "A", "C", "r", "d_rep", "G_discount", "robot_radius", "speed", "cone_cut")


class ParamError(ValueError):
    """A planner parameter or preset is unknown or out of range; the message names it."""


def _canonical_ratio(k: float, eta: float) -> float:
    """k / eta rounded to 12 significant digits, so float rounding of a common scale never leaks into A."""
    return float(f"{k / eta:.12g}")


@dataclass(frozen=True, slots=True)
class APFParams(Checked):
    """Parameters of the multipoint APF(-CC) core.

    A: attraction / repulsion ratio k / eta. eta: repulsion coefficient (only scales the potentials).
    C: collision-cone weight, mu = eta * C. r_m: candidate circle/sphere radius. d_rep_m: repulsion
    range. G_discount: multiplier on the ground distance (3-D). robot_radius_m: vehicle bounding
    radius (repulsion acts on clearance; cones use r_robot + r_obstacle). speed_mps: cruise speed of
    the velocity feed-forward and of the velocity-mode setpoint. cone_cut: > 0 counts an obstacle's
    collision cone only while it is nearer than cone_cut x the goal's distance (1: an obstacle beyond
    the goal, which the thesis's "obstacle behind the goal" case oscillates in front of, has none);
    0 is the thesis's cone.
    """

    ERROR = ParamError

    A: float = bounded(100.0, 0, math.inf, lo_open=True, name="planner parameter A")
    eta: float = bounded(1.0, 0, math.inf, lo_open=True, name="planner parameter eta")
    C: float = bounded(0.0, 0, math.inf, name="planner parameter C")
    r_m: float = bounded(0.2, 0, math.inf, lo_open=True, unit="m", name="planner parameter r")
    d_rep_m: float = bounded(40.0, 0, math.inf, lo_open=True, unit="m", name="planner parameter d_rep")
    G_discount: float = bounded(1.0, 0, math.inf, lo_open=True, name="planner parameter G_discount")
    robot_radius_m: float = bounded(0.2, 0, math.inf, unit="m", name="planner parameter robot_radius")
    speed_mps: float = bounded(0.5, 0, math.inf, lo_open=True, unit="m/s", name="planner parameter speed")
    cone_cut: float = bounded(0.0, 0, math.inf, name="planner parameter cone_cut")

    @property
    def k(self) -> float:
        return self.A * self.eta

    @property
    def mu(self) -> float:
        return self.eta * self.C

    def as_dict(self) -> dict[str, float]:
        return {"k": self.k, "eta": self.eta, "A": self.A, "C": self.C, "r": self.r_m,
                "d_rep": self.d_rep_m, "G_discount": self.G_discount,
                "robot_radius": self.robot_radius_m, "speed": self.speed_mps, "cone_cut": self.cone_cut}

    def with_overrides(self, overrides: dict[str, float]) -> APFParams:
        """Apply NAME=VALUE overrides by their CLI names; k sets A = k / eta (with the final eta)."""
        unknown = sorted(set(overrides) - set(PARAM_NAMES))
        if unknown:
            raise ParamError(f"unknown planner parameter(s) {unknown}; known: {list(PARAM_NAMES)}")
        if "k" in overrides and "A" in overrides:
            raise ParamError("give either k or A (A = k / eta), not both")
        field_of = {"A": "A", "eta": "eta", "C": "C", "r": "r_m", "d_rep": "d_rep_m",
                    "G_discount": "G_discount", "robot_radius": "robot_radius_m", "speed": "speed_mps",
                    "cone_cut": "cone_cut"}
        changes: dict[str, float] = {}
        for name, value in overrides.items():
            if name != "k":
                changes[field_of[name]] = float(value)
        out = replace(self, **changes)
        if "k" in overrides:
            k = float(overrides["k"])
            if not (math.isfinite(k) and k > 0 and out.eta > 0):
                raise ParamError(f"planner parameter k={k!r} must be finite and > 0")
            out = replace(out, A=_canonical_ratio(k, out.eta))
        return out.validate()


@dataclass(frozen=True, slots=True)
class PlannerSpec:
    """Structure of one named planner: planar or 3-D, extra arc points, cones, ground repulsion."""

    name: str
    dims: int
    arc_points: bool
    cone: bool
    ground: bool
    params: APFParams


def _load_presets() -> dict[str, Any]:
    text = resources.files("companion.planning").joinpath("presets.toml").read_text()
    return tomllib.loads(text)


def planner_spec(name: str, preset: str | None = None,
                 overrides: dict[str, float] | None = None) -> PlannerSpec:
    """The spec of planner `name`, with an optional named preset and NAME=VALUE overrides on top."""
    data = _load_presets()
    planners: dict[str, Any] = data["planner"]
    if name not in planners:
        raise ParamError(f"unknown planner {name!r}; known: {sorted(planners)} (gnn needs the [gnn] extra)")
    entry = planners[name]
    merged: dict[str, float] = dict(entry["params"])
    if preset is not None:
        presets: dict[str, Any] = data["preset"]
        if preset not in presets:
            raise ParamError(f"unknown preset {preset!r}; known: {sorted(presets)}")
        merged.update(presets[preset])
    if overrides:
        if "k" in overrides and "A" in overrides:
            raise ParamError("give either k or A (A = k / eta), not both")
        if "k" in overrides:
            merged.pop("A", None)  # the user's k replaces the preset's A
        merged.update(overrides)
    params = APFParams().with_overrides(merged)
    return PlannerSpec(name=name, dims=int(entry["dims"]), arc_points=bool(entry["arc_points"]),
                       cone=bool(entry["cone"]), ground=bool(entry["ground"]), params=params)


def preset_names() -> list[str]:
    return sorted(_load_presets()["preset"])


def planner_names() -> list[str]:
    return sorted(_load_presets()["planner"])

