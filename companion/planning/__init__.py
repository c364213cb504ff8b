"""Pure planners: no I/O, no MAVLink, no simulator. `make_planner` builds one by name."""

from __future__ import annotations

from companion.planning.apf import MultipointAPF, PlannerInputError
from companion.planning.base import Planner
from companion.planning.params import APFParams, ParamError, PlannerSpec, planner_names, planner_spec

__all__ = ["GNN", "APFParams", "MultipointAPF", "ParamError", "Planner", "PlannerInputError", "PlannerSpec",
           "all_planner_names", "make_planner", "planner_names", "planner_spec"]


GNN = "gnn"


def make_planner(name: str, preset: str | None = None, overrides: dict[str, float] | None = None,
                 model: str | None = None) -> Planner:
    """Build planner `name`: apf, apf-arc, apf-cc, apf-cc-3d (optional preset and overrides) or gnn
    (a trained model file; default models/gnn-72x36.pt), which needs the [gnn] extra (torch)."""
    if name == GNN:
        if preset or overrides:
            raise ParamError("planner gnn takes a model file, not presets or parameter overrides")
        try:
            import torch  # noqa: F401
        except ImportError as exc:
            raise ParamError("planner gnn needs PyTorch: pip install 'companion[gnn]' "
                             "(CPU build: pip install torch==2.13.0)") from exc
        from companion.planning.gnn_planner import GnnPlanner
        return GnnPlanner.from_file(model)
    return MultipointAPF(planner_spec(name, preset, overrides))


def all_planner_names() -> list[str]:
    return [*planner_names(), GNN]
