"""`companion tune`: the documented, repeatable search that picks each planner's default parameters.

The product has one default per planner (presets.toml's `[planner.NAME] params`), flown by `run`,
`evaluate` and deploy/ alike. This search is how it was chosen: every combination of a small grid of
parameters flies a fixed set of scenarios (and random-dense seeds) in the fast harness with the
default cruise command; a combination is ranked by the scenarios it completes without a collision,
then by its mean clearance shortfall below `clear_m`, then by mean time to the goal. The best few can
then be flown again in bridge SITL (`--sim sitl`), from the bridge's own sensors, which is where a
default must hold. The results (every combination, every flight's outcome) are written as JSON and a
Markdown table; docs/defaults/ holds the committed ones.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.eval.dispatch import run_all

# the grid searched (parameter -> values) and the scenarios each default must fly, per planner
GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "apf-cc": {"A": (5.0, 10.0, 20.0, 50.0), "C": (10.0, 40.0), "robot_radius": (0.2, 0.3),
               "r": (0.2, 0.5), "cone_cut": (0.0, 1.0)},
    "apf-cc-3d": {"A": (20.0, 50.0, 100.0), "C": (10.0, 40.0), "robot_radius": (0.2,), "r": (0.2, 0.5),
                  "cone_cut": (0.0, 1.0)},
}
SCENARIOS: dict[str, tuple[str, ...]] = {
    "apf-cc": ("single-static", "head-on", "line-of-obstacles", "moving-head-on", "gap-1m", "behind-goal",
               "wall-behind-goal", "wall-9", "u-trap"),
    "apf-cc-3d": ("single-static", "head-on", "line-of-obstacles", "moving-head-on", "gap-1m", "behind-goal",
                  "wall-behind-goal", "over-line-3d", "under-tall-3d", "wall-9", "u-trap", "forest-fast"),
}
RANDOM_SEEDS: dict[str, int] = {"apf-cc": 0, "apf-cc-3d": 10}
CLEAR_M = 0.3          # clearance (centre to surface) below which a flight counts as a near miss


@dataclass(frozen=True, slots=True)
class Flight:
    scenario: str
    seed: int | None
    reached: bool
    collided: bool
    time_s: float | None
    clearance_m: float


def _fly(job: tuple[str, dict[str, float], str, int | None, str]) -> Flight:
    from companion.eval.evaluate import evaluate

    planner, params, scenario, seed, sim = job
    m = evaluate(planner, scenario, sim=sim, seed=seed, overrides=params).result.metrics
    clear = m.closest_approach_m if m.closest_approach_m is not None and math.isfinite(m.closest_approach_m) \
        else 99.0
    return Flight(scenario, seed, m.reached_goal, m.collided, m.path_time_s, clear)


def combinations(grid: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    names = sorted(grid)
    return [dict(zip(names, vals, strict=True)) for vals in itertools.product(*(grid[n] for n in names))]


def rank_key(flights: Sequence[Flight]) -> tuple[float, float, float]:
    """Smaller is better: missed goals (a collision counts double), clearance shortfall, mean time."""
    missed = sum(2 if f.collided else 0 if f.reached else 1 for f in flights)
    short = sum(max(0.0, CLEAR_M - f.clearance_m) for f in flights) / max(len(flights), 1)
    times = [f.time_s for f in flights if f.reached and f.time_s is not None]
    mean_t = sum(times) / len(times) if times else math.inf
    return (float(missed), round(short, 4), mean_t)


def search(planner: str, *, sim: str = "kinematic", candidates: list[dict[str, float]] | None = None,
           scenarios: Sequence[str] | None = None, seeds: int | None = None, jobs: int = 2,
           progress: Callable[[int, int], None] | None = None, ray_address: str = "") -> list[dict[str, Any]]:
    """Fly every candidate over the planner's scenario set; rows sorted best first."""
    cands = candidates if candidates is not None else combinations(GRIDS[planner])
    scen: list[tuple[str, int | None]] = [(s, None) for s in (scenarios or SCENARIOS[planner])]
    scen += [("random-dense", k) for k in range(RANDOM_SEEDS.get(planner, 0) if seeds is None else seeds)]
    work = [(planner, c, s, k, sim) for c in cands for s, k in scen]
    finished = 0

    def one_done(_i: int) -> None:
        nonlocal finished
        finished += 1
        if progress is not None:
            progress(finished, len(work))

    flights: list[Flight] = run_all(_fly, work, max(1, jobs), ray_address, one_done)
    rows = []
    n = len(scen)
    for i, c in enumerate(cands):
        mine = flights[i * n:(i + 1) * n]
        key = rank_key(mine)
        rows.append({"params": c, "missed": key[0], "clearance_shortfall_m": key[1],
                     "mean_time_s": None if math.isinf(key[2]) else round(key[2], 3),
                     "flights": [{"scenario": f.scenario, "seed": f.seed, "reached": f.reached,
                                  "collided": f.collided, "time_s": f.time_s,
                                  "clearance_m": round(f.clearance_m, 3)} for f in mine]})
    rows.sort(key=lambda r: (r["missed"], r["clearance_shortfall_m"],
                             math.inf if r["mean_time_s"] is None else r["mean_time_s"]))
    return rows


def markdown(planner: str, sim: str, rows: list[dict[str, Any]], top: int = 15) -> str:
    names = sorted(rows[0]["params"]) if rows else []
    out = [f"# Default search: {planner} ({sim})", "",
           f"Generated by `companion tune --planner {planner} --sim {sim}`; ranked by goals missed "
           f"(a collision counts twice), then mean clearance shortfall below {CLEAR_M} m, then mean time.",
           f"{len(rows)} combinations, {len(rows[0]['flights']) if rows else 0} flights each.", "",
           "| rank | " + " | ".join(names) + " | missed | shortfall m | mean time s | failed |",
           "|---" * (len(names) + 5) + "|"]
    for i, r in enumerate(rows[:top]):
        failed = ", ".join(f"{f['scenario']}{'' if f['seed'] is None else '#' + str(f['seed'])}"
                           f"{' (hit)' if f['collided'] else ''}" for f in r["flights"] if not f["reached"])
        out.append(f"| {i + 1} | " + " | ".join(f"{r['params'][n]:g}" for n in names)
                   + f" | {r['missed']:g} | {r['clearance_shortfall_m']:.3f} | "
                   + (f"{r['mean_time_s']:.2f}" if r["mean_time_s"] is not None else "-") + f" | {failed or '-'} |")
    return "\n".join(out) + "\n"


def write(planner: str, sim: str, rows: list[dict[str, Any]], out_dir: str | Path) -> tuple[Path, Path]:
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    js, md = d / f"{planner}-{sim}.json", d / f"{planner}-{sim}.md"
    js.write_text(json.dumps({"planner": planner, "sim": sim, "rows": rows}, indent=1) + "\n")
    md.write_text(markdown(planner, sim, rows))
    return js, md


def add_subcommand(sub: Any) -> None:
    """`companion tune` on the command line (wired by companion.commands.campaigns)."""
    tu = sub.add_parser("tune", help="the search that picks a planner's default parameters (docs/defaults/)",
                        description="Fly every combination of the planner's parameter grid over its scenario "
                                    "set in the fast harness (or only the best --top in SITL) and rank them.")
    tu.add_argument("--planner", required=True, choices=sorted(GRIDS), help="the planner whose defaults to search")
    tu.add_argument("--sim", default="kinematic", choices=["kinematic", "sitl"],
                    help="where candidates are flown (default kinematic)")
    tu.add_argument("--top", type=int, default=0, metavar="N",
                    help="fly only the N best of an earlier kinematic search (its JSON in --out) in --sim")
    tu.add_argument("--seeds", type=int, default=None, help="random-dense seeds (default: the planner's)")
    tu.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    tu.add_argument("--ray-address", default="", metavar="ADDR",
                    help="fly on a Ray cluster's workers instead (ADDR as `ray start` prints it; the ray extra)")
    tu.add_argument("--out", default="docs/defaults", help="folder for PLANNER-SIM.json and .md")
    tu.set_defaults(func=run)


def run(args: Any) -> int:
    import sys

    cands = None
    if args.top:
        prior = json.loads((Path(args.out) / f"{args.planner}-kinematic.json").read_text())
        cands = [r["params"] for r in prior["rows"][:args.top]]
    tty = sys.stderr.isatty()

    def progress(i: int, n: int) -> None:
        if tty:
            print(f"\rtune {args.planner} ({args.sim}): {i}/{n} flights", end="" if i < n else "\n",
                  file=sys.stderr, flush=True)

    rows = search(args.planner, sim=args.sim, candidates=cands, seeds=args.seeds, jobs=args.jobs,
                  progress=progress, ray_address=args.ray_address)
    js, md = write(args.planner, args.sim, rows, args.out)
    best = rows[0]
    print(f"best {args.planner} ({args.sim}): {best['params']} missed {best['missed']:g}, "
          f"mean time {best['mean_time_s']} s; wrote {js} and {md}")
    return 0
