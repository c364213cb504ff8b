"""Pure planners: no I/O, no MAVLink, no simulator. `make_planner` builds one by name."""

from __future__ import annotations

from companion.planning.apf import MultipointAPF
from companion.planning.base import CollectiveThrust, Planner, PlannerInputError, RatePlanner, StatefulPlanner
from companion.planning.params import PARAM_NAMES, APFParams, ParamError, PlannerSpec, planner_names, planner_spec
from companion.planning.params import preset_names as apf_preset_names

__all__ = [
    "AUTO",
    "BASELINES",
    "BY_DATA",
    "GNN",
    "APFParams",
    "CollectiveThrust",
    "MultipointAPF",
    "ParamError",
    "Planner",
    "PlannerInputError",
    "PlannerSpec",
    "RatePlanner",
    "StatefulPlanner",
    "all_param_names",
    "all_planner_names",
    "all_preset_names",
    "make_planner",
    "planner_choices",
    "planner_names",
    "planner_spec",
    "resolve_planner",
]


GNN = "gnn"
BASELINES = ("bendyruler", "px4-cp")   # reference planners from ArduPilot and PX4 (planning/baselines/)
# the default: the planner for the range data the vehicle has. Planar data (a scan, sectors, rangefinders)
# flies apf-cc; 3-D data (OBSTACLE_DISTANCE_3D, a range image, a 3-D scenario) apf-cc-3d, which can also go
# over and under what it sees (docs/comparison.md: both fly every shipped scenario without a collision)
AUTO = "auto"
BY_DATA = {2: "apf-cc", 3: "apf-cc-3d"}


def resolve_planner(name: str, dims: int) -> str:
    """The planner `name` means with `dims`-D range data: itself, or for `auto` the default for that data."""
    if name != AUTO:
        return name
    if dims not in BY_DATA:
        raise ParamError(f"range data is 2-D or 3-D, not {dims}-D")
    return BY_DATA[dims]


def planner_choices() -> list[str]:
    """What a user may name: `auto` (the default) and every planner."""
    return [AUTO, *all_planner_names()]


def make_planner(name: str, preset: str | None = None, overrides: dict[str, float] | None = None,
                 model: str | None = None, grid: str | None = None) -> Planner:
    """Build planner `name`: apf, apf-arc, apf-cc, apf-cc-3d (optional preset and overrides) or gnn
    (a trained model file; default models/gnn-72x36.pt), which needs the [gnn] extra (torch).

    grid ("72x36" when None) is the DVZ grid the gnn model must have been trained on."""
    if name in BASELINES:
        return _make_baseline(name, preset, overrides, model, grid)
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


def _make_baseline(name: str, preset: str | None, overrides: dict[str, float] | None, model: str | None,
               grid: str | None) -> Planner:
    """bendyruler or px4-cp, from the autopilot's defaults, an optional preset and overrides."""
    if model or grid:
        raise ParamError(f"a model file and a DVZ grid are gnn settings; planner {name} has neither")
    from companion.planning.baselines.bendyruler import BendyRuler
    from companion.planning.baselines.px4_cp import CollisionPrevention

    if name == "bendyruler":
        return BendyRuler.build(preset, overrides)
    return CollisionPrevention.build(preset, overrides)


def all_planner_names() -> list[str]:
    return [*planner_names(), *BASELINES, GNN]


def all_param_names() -> list[str]:
    """Every --param name some planner takes: the APF planners' and the baselines' (their autopilots' names)."""
    from companion.planning.baselines import bendyruler, px4_cp
    from companion.planning.baselines import params as baseline_params

    return list(dict.fromkeys([*PARAM_NAMES, *baseline_params.names(bendyruler.BendyRulerParams),
                               *baseline_params.names(px4_cp.CollisionPreventionParams)]))


def all_preset_names() -> list[str]:
    """Every --preset name: the APF presets (presets.toml) and the baselines' (baselines/presets.toml)."""
    from companion.planning.baselines import params as baseline_params

    return sorted({*apf_preset_names(), *(n for b in BASELINES for n in baseline_params.preset_names(b))})
