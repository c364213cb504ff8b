"""Pure planners: no I/O, no MAVLink, no simulator. `make_planner` builds one by name."""

from __future__ import annotations

from companion.planning.apf import MultipointAPF, PlannerInputError
from companion.planning.base import Planner
from companion.planning.params import APFParams, ParamError, PlannerSpec, planner_names, planner_spec

__all__ = ["GNN", "APFParams", "MultipointAPF", "ParamError", "Planner", "PlannerInputError", "PlannerSpec",
           "all_planner_names", "make_planner", "planner_names", "planner_spec"]


GNN = "gnn"


def make_planner(name: str, preset: str | None = None, overrides: dict[str, float] | None = None,
                 model: str | None = None, grid: str | None = None) -> Planner:
    """Build planner `name`: apf, apf-arc, apf-cc, apf-cc-3d (optional preset and overrides) or gnn
    (a trained model file; default models/gnn-72x36.pt), which needs the [gnn] extra (torch).

    grid ("72x36" when None) is the DVZ grid the gnn model must have been trained on."""
    if name != GNN and grid:
        raise ParamError(f"a DVZ grid ({grid!r}) is a gnn setting; planner {name} has none")
    if name == GNN:
        if preset or overrides:
            raise ParamError("planner gnn takes a model file, not presets or parameter overrides")
        try:
            import torch  # noqa: F401
        except ImportError as exc:
            raise ParamError("planner gnn needs PyTorch: pip install 'companion-avoid[gnn]' "
                             "(CPU build: pip install torch==2.13.0)") from exc
        from companion.perception.dvz import DvzGrid
        from companion.planning.gnn_planner import GnnPlanner

        try:
            g = DvzGrid.parse(grid or "72x36")
        except ValueError as exc:
            raise ParamError(f"planner.grid: {exc}") from None
        return GnnPlanner.from_file(model, (g.n_theta, g.n_phi))
    return MultipointAPF(planner_spec(name, preset, overrides))


def all_planner_names() -> list[str]:
    return [*planner_names(), GNN]
