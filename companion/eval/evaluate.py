"""`companion evaluate`: fly one scenario, or a k x eta sweep, and report design.md section 9's JSON."""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.eval.harness import THESIS_HARNESS, FlightResult, HarnessConfig, fly
from companion.eval.sitl import SitlResult
from companion.planning import AUTO, MultipointAPF, Planner, make_planner, resolve_planner
from companion.planning.cruise import CRUISE
from companion.world.scenario import Scenario, load_scenario


@dataclass(frozen=True, slots=True)
class Evaluation:
    planner: str
    scenario: Scenario
    sim: str
    params: dict[str, float]
    result: FlightResult | SitlResult
    sensors: str = "scan"

    def as_json(self, with_trajectory: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "planner": self.planner, "scenario": self.scenario.name, "sim": self.sim,
            "seed": self.scenario.seed, "params": self.params, "sensors": self.sensors,
        }
        out.update(self.result.metrics.as_dict())
        out["real_time_factor"] = _finite(self.result.real_time_factor)
        out["planner_errors"] = self.result.planner_errors
        out["trajectory_sha256"] = trajectory_digest(self.result)
        if with_trajectory:
            out["trajectory"] = self.result.trajectory()
        return out


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def trajectory_digest(result: FlightResult | SitlResult) -> str:
    """SHA-256 of the trajectory's raw float64 bytes: equal digests mean equal to the bit."""
    return hashlib.sha256(result.pos_m.tobytes() + result.t_s.tobytes()).hexdigest()


def evaluate(planner: str, scenario: str, *, sim: str = "kinematic", seed: int | None = None,
             preset: str | None = None, overrides: dict[str, float] | None = None,
             harness: HarnessConfig | None = None, model: str | None = None,
             grid: str | None = None, progress: Callable[[float], None] | None = None,
             sensors: str = "scan") -> Evaluation:
    """Fly one scenario; `progress` (a progress bar) is told the simulated seconds flown. Planner `auto` flies
    the default for the scenario's range data (apf-cc in 2-D, apf-cc-3d in 3-D or with a depth camera), as the
    service would. `sensors` (SITL only; companion.eval.sitl.SENSORS): what the vehicle carries; the kinematic
    harness knows the world exactly and flies "scan" only."""
    if sim == "kinematic" and sensors != "scan":
        raise ValueError(f"--sensors {sensors} needs --sim sitl: the kinematic harness has no sensors (it knows "
                         "every obstacle exactly), so only --sensors scan means anything there")
    if planner == AUTO:
        planner = resolve_planner(planner, 3 if "depth" in sensors else load_scenario(scenario, seed).dims)
    if sim == "sitl":
        from companion.eval.sitl import fly_sitl

        res = fly_sitl(scenario, planner, seed=seed, preset=preset, overrides=overrides,
                       max_time_s=harness.max_time_s if harness else None, model=model, grid=grid,
                       progress=progress, sensors=sensors)
        pl = make_planner(planner, preset, overrides, model, grid)
        return Evaluation(planner, res.scenario, sim, planner_params(pl), res, sensors)
    if sim != "kinematic":
        raise ValueError(f"--sim {sim!r} must be kinematic or sitl")
    sc = load_scenario(scenario, seed)
    pl = make_planner(planner, preset, overrides, model, grid)
    _check_rate_planner(pl, harness or HarnessConfig())
    result = fly(sc, pl, harness, progress=progress)
    return Evaluation(planner, sc, sim, planner_params(pl), result)


def _check_rate_planner(pl: Planner, harness: HarnessConfig) -> None:
    """A trained network flies as it was trained: refuse harness settings that would change that silently."""
    model = getattr(pl, "model", None)
    if model is None:
        return
    if harness.planner_hz < model.control_hz:
        raise ValueError(f"--planner-hz {harness.planner_hz:g} is below the gnn model's control rate "
                         f"{model.control_hz:g} Hz: the network would run slower than it was trained")
    if harness.setpoint_mode not in ("position", CRUISE):     # the defaults: a rate planner ignores them
        raise ValueError(f"--setpoint-mode {harness.setpoint_mode} is for the APF planners; gnn sends body rates")
    if harness.airframe != model.airframe:
        warnings.warn(f"flying a gnn model trained for {model.airframe} on {harness.airframe}", stacklevel=2)


def planner_params(pl: Planner) -> dict[str, float]:
    """The numbers that define a planner's behaviour, for the JSON report."""
    if isinstance(pl, MultipointAPF):
        return pl.params.as_dict()
    model = getattr(pl, "model", None)
    return {"control_hz": float(model.control_hz), "n_params": float(model.arch.n_params)} if model else {}


def parse_values(spec: str) -> tuple[str, list[float]]:
    """'k=0.1,1,10' -> ('k', [0.1, 1.0, 10.0])."""
    name, sep, vals = spec.partition("=")
    if not sep or not vals:
        raise ValueError(f"--sweep item {spec!r} must look like NAME=V1,V2,...")
    try:
        return name.strip(), [float(v) for v in vals.split(",")]
    except ValueError:
        raise ValueError(f"--sweep item {spec!r}: values must be numbers") from None


def sweep(planner: str, scenario: str, specs: list[str], *, preset: str | None = None,
          overrides: dict[str, float] | None = None, harness: HarnessConfig | None = None
          ) -> dict[str, Any]:
    """Fly every (k, eta) pair; the thesis's tables of time to completion and closest approach."""
    axes = dict(parse_values(s) for s in specs)
    if set(axes) != {"k", "eta"}:
        raise ValueError(f"--sweep needs exactly k=... and eta=..., got {sorted(axes)}")
    cells: list[dict[str, Any]] = []
    for k in axes["k"]:
        for eta in axes["eta"]:
            ov = {**(overrides or {}), "k": k, "eta": eta}
            ev = evaluate(planner, scenario, preset=preset, overrides=ov, harness=harness or THESIS_HARNESS)
            m = ev.result.metrics
            cells.append({"k": k, "eta": eta, "A": ev.params["A"],
                          "time_s": m.path_time_s if m.reached_goal else None,
                          "reached_goal": m.reached_goal, "collided": m.collided,
                          "closest_approach_m": m.closest_approach_m,
                          "trajectory_sha256": trajectory_digest(ev.result)})
    by_ratio: dict[float, set[str]] = {}
    for c in cells:
        by_ratio.setdefault(c["A"], set()).add(c["trajectory_sha256"])
    return {"planner": planner, "scenario": scenario, "k": axes["k"], "eta": axes["eta"], "cells": cells,
            "equal_ratio_identical": all(len(v) == 1 for v in by_ratio.values())}


def format_sweep(data: dict[str, Any]) -> str:
    """Two text tables as in the thesis (rows k, columns eta), plus the ratio-invariance verdict."""
    ks, etas = data["k"], data["eta"]
    cell = {(c["k"], c["eta"]): c for c in data["cells"]}

    def table(title: str, key: str, fmt: str) -> list[str]:
        lines = [title, f"{'':>10}" + "".join(f"{'eta=' + format(e, 'g'):>14}" for e in etas)]
        for k in ks:
            row = f"{'k=' + format(k, 'g'):>10}"
            for e in etas:
                c = cell[(k, e)]
                v = c[key]
                tag = "" if c["reached_goal"] else (" (hit)" if c["collided"] else " (no)")
                row += f"{(format(v, fmt) if v is not None else '-') + tag:>14}"
            lines.append(row)
        return lines

    out = [f"{data['planner']} on {data['scenario']}"]
    out += [*table("Time to completion (s)", "time_s", ".2f"), ""]
    out += [*table("Distance of closest approach (m)", "closest_approach_m", ".3f"), ""]
    verdict = "yes" if data["equal_ratio_identical"] else "NO"
    out.append(f"equal k/eta ratios gave bit-identical trajectories: {verdict}")
    return "\n".join(out)
