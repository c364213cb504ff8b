"""`companion compare`: every planner x every scenario (x N seeds for the generated ones), side by side.

The flights are independent, so they are spread over a process pool; each returns a small summary
(and, for the first seed, a thinned trajectory for the figures). Aggregates per planner x scenario:
success rate (goal reached, no collision), mean time, mean speed (path length / time), closest
approach, path length over straight-line length, mean curvature (over successful flights) and the
planner's compute p99 (median over flights). A density sweep flies random-dense with its obstacle
counts scaled. compare_report.py turns the result into docs/comparison.md, its JSON and the figures.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.compat import tomllib
from companion.core.fields import Checked, Rule, bounded, checked, one_of, vector
from companion.core.tomlio import write_toml
from companion.eval.dispatch import run_all
from companion.eval.sitl import SENSORS
from companion.planning import BASELINES, all_planner_names
from companion.vehicle.airframe import AirframeError, load_airframe
from companion.world.scenario import load_scenario, scenario_names

SEEDED = ("random-dense", "forest-fast")           # generated scenarios: flown once per seed
DEFAULT_PLANNERS = ("apf", "apf-arc", "apf-cc", "apf-cc-3d", "bendyruler:indoor", "px4-cp")
DEFAULT_DENSITIES = (0.5, 1.0, 1.5, 2.0)            # multiples of random-dense's obstacle counts
TRAJECTORY_EVERY = 8                                # keep one physics sample in 8 for the figures


class CompareError(ValueError):
    """A compare option names an unknown planner, preset, scenario, or an impossible count."""


@dataclass(frozen=True, slots=True)
class Job:
    """One flight: planner spec (NAME or NAME:PRESET), scenario name or file, seed, and its label."""

    planner: str
    scenario: str
    label: str
    seed: int | None
    sim: str
    keep_trajectory: bool
    density: float | None = None       # density sweep: the random-dense multiple this flight belongs to
    max_time_s: float | None = None
    scenario_toml: str = ""            # a generated scenario's file itself: the job flies on any machine (Ray)
    sensors: str = "scan"              # SITL: what the vehicle carries (companion.eval.sitl.SENSORS)
    airframe: str = "ardrone2-indoor"  # kinematic: the vehicle flown (companion/vehicle/airframes)
    cruise_speed_mps: float | None = None   # kinematic: the cruise speed; None: the airframe's


def _airframe_problem(name: str) -> str | None:
    """Why --airframe names no shipped airframe (None: it does)."""
    try:
        load_airframe(name)
    except AirframeError as e:
        return str(e)
    return None


def _planners_problem(specs: tuple[str, ...]) -> str | None:
    """Why --planners names no planners it can fly (None: it does): none, or one unknown (split_spec)."""
    if not specs:
        return "needs at least one planner"
    for spec in specs:
        try:
            split_spec(spec)
        except CompareError as e:
            return f": {e}"
    return None


def _scenarios_problem(names: tuple[str, ...]) -> str | None:
    known = scenario_names()
    unknown = [sc for sc in names if sc not in known]
    return f"names unknown scenario {unknown[0]!r}; known: {known}" if unknown else None


@dataclass(frozen=True, slots=True)
class CompareConfig(Checked):
    ERROR = CompareError
    RULES = (Rule("sensors", lambda c: c.sensors == "scan" or c.sim == "sitl",
                  "needs --sim sitl: the kinematic harness has no sensors (it knows every obstacle exactly)"),
             Rule("airframe", lambda c: c.sim == "kinematic" or c.airframe == "ardrone2-indoor",
                  "needs --sim kinematic: in SITL the bridge's vehicle is its own airframe"),
             Rule("cruise_speed_mps", lambda c: c.sim == "kinematic" or c.cruise_speed_mps is None,
                  "needs --sim kinematic: in SITL the service flies its own config's cruise"))

    sim: str = one_of("kinematic", ("kinematic", "sitl"), name="--sim")
    seeds: int = bounded(10, 1, 10_000, name="--seeds")
    planners: tuple[str, ...] = checked(DEFAULT_PLANNERS, problem=_planners_problem, name="--planners")
    # () = every shipped scenario
    scenarios: tuple[str, ...] = checked((), problem=_scenarios_problem, name="--scenarios")
    densities: tuple[float, ...] = vector(DEFAULT_DENSITIES, None, 0, 10, lo_open=True, name="--densities")
    jobs: int = bounded(os.cpu_count() or 1, 1, 256, name="--jobs")
    max_time_s: float | None = bounded(None, 0, 1e6, lo_open=True, unit="s", name="--max-time", optional=True)
    quiet: bool = False
    ray_address: str = ""                            # fly on a Ray cluster's workers (the ray extra)
    # SITL: what the vehicle carries
    sensors: str = one_of("scan", SENSORS, name="--sensors")
    # kinematic: the vehicle and its cruise speed (None: the airframe's)
    airframe: str = checked("ardrone2-indoor", problem=_airframe_problem, name="--airframe")
    cruise_speed_mps: float | None = bounded(None, 0, 100, lo_open=True, unit="m/s", name="--cruise-speed",
                                             optional=True)


def split_spec(spec: str) -> tuple[str, str | None]:
    """'bendyruler:indoor' -> ('bendyruler', 'indoor'); 'apf' -> ('apf', None); unknown names refused."""
    name, _, preset = spec.partition(":")
    if name not in all_planner_names():
        raise CompareError(f"unknown planner {name!r} in --planners; known: {all_planner_names()}")
    if preset:
        from companion.planning import make_planner

        try:
            make_planner(name, preset)
        except ValueError as e:
            raise CompareError(f"--planners {spec}: {e}") from None
    return name, preset or None


def density_file(scale: float, workdir: Path) -> Path:
    """random-dense with its static and moving counts scaled by `scale`, written as a scenario file."""
    text = resources.files("companion.world").joinpath("scenarios").joinpath("random-dense.toml").read_text()
    data = tomllib.loads(text)
    rnd = dict(data["random"])
    rnd["n_static"] = max(1, round(rnd["n_static"] * scale))
    rnd["n_moving"] = round(rnd["n_moving"] * scale)
    data["random"] = rnd
    data["name"] = f"random-dense-x{scale:g}"
    return write_toml(workdir / f"random-dense-x{scale:g}.toml", data)


def obstacles_per_m2(scenario: str) -> float:
    """Obstacles per square metre of the area a generated scenario scatters them over."""
    sc = load_scenario(scenario)
    rnd = sc.extra["random"]
    half = float(rnd.get("half_width_m", 3.0))
    clear = float(rnd.get("clear_radius_m", 1.0))
    length = abs(sc.goal_m[1] - sc.start_m[1]) - 2 * clear
    return len(sc.obstacles) / (2 * half * length)


def plan_jobs(cfg: CompareConfig, workdir: Path) -> list[Job]:
    """Every flight of a comparison: fixed scenarios once, seeded ones per seed, then the density sweep."""
    scenarios = cfg.scenarios or tuple(scenario_names())
    jobs: list[Job] = []
    for spec in cfg.planners:
        for sc in scenarios:
            seeds: Iterable[int | None] = range(cfg.seeds) if sc in SEEDED else (None,)
            for s in seeds:
                jobs.append(Job(spec, sc, sc, s, cfg.sim, keep_trajectory=s in (None, 0), max_time_s=cfg.max_time_s,
                                sensors=cfg.sensors, airframe=cfg.airframe, cruise_speed_mps=cfg.cruise_speed_mps))
        for d in cfg.densities:
            if d == 1.0 and "random-dense" in scenarios:
                continue                      # the same flights as random-dense itself: reused, not flown twice
            path = density_file(d, workdir)
            jobs += [Job(spec, str(path), f"random-dense-x{d:g}", s, cfg.sim, False, d, cfg.max_time_s,
                         path.read_text(), cfg.sensors, cfg.airframe, cfg.cruise_speed_mps)
                     for s in range(cfg.seeds)]
    return jobs


def fly_job(job: Job) -> dict[str, Any]:
    """Fly one job and summarise it (runs in a worker process)."""
    from companion.eval.evaluate import evaluate
    from companion.eval.harness import HarnessConfig

    name, preset = split_spec(job.planner)
    harness = HarnessConfig(max_time_s=job.max_time_s, airframe=job.airframe, cruise_speed_mps=job.cruise_speed_mps)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="companion-job-") as tmp:
        scenario = job.scenario
        if job.scenario_toml:                  # written where this worker can read it
            scenario = str(Path(tmp) / Path(job.scenario).name)
            Path(scenario).write_text(job.scenario_toml)
        ev = evaluate(name, scenario, sim=job.sim, seed=job.seed, preset=preset, harness=harness, sensors=job.sensors)
    res = ev.result
    m = res.metrics
    straight = float(np.linalg.norm(ev.scenario.goal - ev.scenario.start))
    t = m.path_time_s
    out: dict[str, Any] = {
        "planner": job.planner, "scenario": job.label, "seed": job.seed, "density": job.density, "sensors": job.sensors,
        "reached_goal": m.reached_goal, "collided": m.collided, "success": m.reached_goal and not m.collided,
        "time_s": t, "path_length_m": m.path_length_m, "straight_m": straight,
        "mean_speed_mps": m.path_length_m / t if t else None, "closest_approach_m": m.closest_approach_m,
        "mean_curvature": m.mean_curvature, "compute_us_p99": m.compute_us_p99,
        "planner_errors": res.planner_errors, "n_obstacles": len(ev.scenario.obstacles),
        "wall_s": time.perf_counter() - t0,
    }
    if m.collided and len(ev.scenario.obstacles):      # what it hit: a mover, or a standing obstacle
        hit = int(ev.scenario.world().surface_distance(res.pos_m[-1:], res.obstacle_pos_m[-1:])[0].argmin())
        out["hit_moving"] = ev.scenario.obstacles[hit].moving
    if job.keep_trajectory:
        out["trajectory"] = np.round(res.pos_m[::TRAJECTORY_EVERY], 4).tolist()
        k = res.closest_index if res.closest_index >= 0 else len(res.t_s) - 1
        out["obstacles_at_closest"] = np.round(res.obstacle_pos_m[k], 4).tolist() if len(ev.scenario.obstacles) else []
    return out


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def aggregate(flights: list[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    """Per (planner, key) group: the comparison's metrics. key is 'scenario' or 'density'."""
    groups: dict[tuple[str, Any], list[dict[str, Any]]] = {}
    for f in flights:
        groups.setdefault((f["planner"], f[key]), []).append(f)
    cells = []
    for (planner, k), fs in groups.items():
        ok = [f for f in fs if f["success"]]
        closest = [f["closest_approach_m"] for f in fs if f["closest_approach_m"] is not None]
        p99 = [f["compute_us_p99"] for f in fs if f["compute_us_p99"] is not None]
        cells.append({
            "planner": planner, key: k, "n": len(fs), "success_rate": len(ok) / len(fs),
            "collision_rate": sum(f["collided"] for f in fs) / len(fs),
            "mean_time_s": _mean([f["time_s"] for f in ok]),
            "mean_speed_mps": _mean([f["mean_speed_mps"] for f in ok]),
            "closest_approach_m": min(closest) if closest else None,
            "path_ratio": _mean([f["path_length_m"] / f["straight_m"] for f in ok]),
            "mean_curvature": _mean([f["mean_curvature"] for f in ok]),
            "compute_us_p99": float(np.median(p99)) if p99 else None,
        })
    return cells


class Progress:
    """A one-line progress bar on a terminal (stderr); nothing when piped or quiet."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.done, self.t0 = total, 0, time.monotonic()
        self.on = not quiet and sys.stderr.isatty()

    def step(self, what: str) -> None:
        self.done += 1
        if not self.on:
            return
        width = 30
        k = int(width * self.done / self.total)
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done)
        sys.stderr.write(f"\rcompare [{'#' * k}{'.' * (width - k)}] {self.done}/{self.total} "
                         f"{el:.0f} s, ~{eta:.0f} s left  {what[:40]:<40}")
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_jobs(jobs: list[Job], workers: int, on_done: Callable[[Job], None], ray_address: str = ""
             ) -> list[dict[str, Any]]:
    """Fly the jobs (companion.eval.dispatch: here, a spawn pool, or a Ray cluster); results in the jobs' order."""
    return run_all(fly_job, jobs, workers, ray_address, lambda i: on_done(jobs[i]))


def compare(cfg: CompareConfig) -> dict[str, Any]:
    """Fly every job and return the comparison: config, per-cell aggregates, density sweep and flights."""
    cfg.validate()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="companion-compare-") as tmp:
        jobs = plan_jobs(cfg, Path(tmp))
        bar = Progress(len(jobs), cfg.quiet)
        flights = run_jobs(jobs, min(cfg.jobs, len(jobs)), lambda j: bar.step(f"{j.planner} {j.label}"),
                           cfg.ray_address)
    wall = time.perf_counter() - t0
    cells = aggregate([f for f in flights if f["density"] is None], "scenario")
    sweep = [f for f in flights if f["density"] is not None]
    if 1.0 in cfg.densities:              # random-dense itself is the sweep's 1x point
        sweep += [{**f, "density": 1.0} for f in flights if f["scenario"] == "random-dense" and f["density"] is None]
    dens = aggregate(sweep, "density") if cfg.densities else []
    base = obstacles_per_m2("random-dense")
    for d in dens:
        d["obstacles_per_m2"] = base * d["density"]
    return {
        "config": {**asdict(cfg), "planners": list(cfg.planners), "scenarios": list(cfg.scenarios or scenario_names())},
        "params": _params(cfg.planners), "wall_s": wall, "flights_flown": len(flights),
        "cells": cells, "density": dens, "flights": flights,
    }


def _params(specs: Iterable[str]) -> dict[str, dict[str, float]]:
    """Each planner spec's parameters, as flown (reported beside the numbers)."""
    from companion.eval.evaluate import planner_params
    from companion.planning import make_planner

    out: dict[str, dict[str, float]] = {}
    for spec in specs:
        name, preset = split_spec(spec)
        pl = make_planner(name, preset)
        out[spec] = pl.params.as_dict() if name in BASELINES else planner_params(pl)  # type: ignore[attr-defined]
    return out
