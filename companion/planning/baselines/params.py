"""Parameters of the reference peer planners (bendyruler, px4-cp): the autopilots' own names and bounds.

Each peer's parameters are a frozen dataclass (companion.core.fields.Checked) whose fields declare their CLI /
autopilot name and bounds (`bounded(..., name="CP_DIST")`). Overrides and presets (baselines/presets.toml) are
applied by that name and validated, so an error always names the parameter, its value and its range.
"""

from __future__ import annotations

from dataclasses import fields, replace
from importlib import resources
from typing import TYPE_CHECKING, Any, TypeVar

from companion.core.compat import tomllib
from companion.core.fields import Checked
from companion.planning.params import ParamError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

P = TypeVar("P", bound="DataclassInstance")


def names(cls: type) -> dict[str, str]:
    """CLI name -> field of a peer's parameters, in declaration order."""
    return {f.metadata.get("name") or f.name: f.name for f in fields(cls)}


def with_overrides(params: P, overrides: dict[str, float], planner: str) -> P:
    """Apply NAME=VALUE overrides by their CLI names and validate the result."""
    by_name = names(type(params))
    unknown = sorted(set(overrides) - set(by_name))
    if unknown:
        raise ParamError(f"unknown parameter(s) {unknown} for planner {planner}; known: {list(by_name)}")
    changes: dict[str, float] = {}
    for name, value in overrides.items():
        try:
            changes[by_name[name]] = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"planner {planner}: parameter {name}={value!r} must be a number") from None
    out = replace(params, **changes)
    if isinstance(out, Checked):
        out.validate()
    return out


def as_dict(params: DataclassInstance) -> dict[str, float]:
    """The parameters by CLI name, for reports."""
    return {name: float(getattr(params, attr)) for name, attr in names(type(params)).items()}


def _presets() -> dict[str, Any]:
    text = resources.files("companion.planning.baselines").joinpath("presets.toml").read_text()
    return tomllib.loads(text)


def preset(planner: str, name: str) -> dict[str, float]:
    """The NAME=VALUE table of preset `name` for peer `planner` (baselines/presets.toml)."""
    table: dict[str, Any] = _presets().get(planner, {}).get("preset", {})
    if name not in table:
        raise ParamError(f"unknown preset {name!r} for planner {planner}; known: {sorted(table)}")
    out: dict[str, float] = dict(table[name])
    return out


def preset_names(planner: str) -> list[str]:
    return sorted(_presets().get(planner, {}).get("preset", {}))
