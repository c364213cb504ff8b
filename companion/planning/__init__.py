"""Pure planners: no I/O, no MAVLink, no simulator. `make_planner` builds one by name."""

from __future__ import annotations

from companion.planning.apf import MultipointAPF, PlannerInputError
from companion.planning.base import Planner
from companion.planning.params import APFParams, ParamError, PlannerSpec, planner_names, planner_spec

__all__ = ["APFParams", "MultipointAPF", "ParamError", "Planner", "PlannerInputError", "PlannerSpec",
           "make_planner", "planner_names", "planner_spec"]


def make_planner(name: str, preset: str | None = None,
                 overrides: dict[str, float] | None = None) -> MultipointAPF:
    """Build planner `name` (apf, apf-arc, apf-cc, apf-cc-3d) with an optional preset and overrides."""
    return MultipointAPF(planner_spec(name, preset, overrides))
