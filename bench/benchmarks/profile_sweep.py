"""SITL flights side by side: the bridge's autopilot profiles and what the vehicle carries, over seed scenarios
and random-dense seeds, each flight flown in every variant in turn in one run, with the defaults.

    .venv/bin/python bench/benchmarks/profile_sweep.py [--profiles px4 ardrone] [--planners apf-cc apf-cc-3d]
                                            [--sensors scan] [--scenarios NAME ... | all] [--seeds 20] [--jobs 1]
                                            [--json bench/profile-sweep-latest.json]

    # the camera against the scanner: every shipped scenario, random-dense 0-19, three planners
    .venv/bin/python bench/benchmarks/profile_sweep.py --profiles px4 --sensors scan depth --scenarios all \
        --planners apf-cc-3d gnn bendyruler --jobs 2 --json bench/camera-sweep-latest.json

A planner is NAME or NAME:PRESET. Prints one row per flight and a summary per (profile, sensors, planner):
flights, reached, contacts, mean time over the flights every variant of that planner reached, and the least
hull clearance (closest approach to an obstacle's surface less the vehicle's 0.2 m hull). Writes the rows to
the JSON file and a markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from companion.eval.compare import SEEDED
from companion.eval.evaluate import evaluate
from companion.eval.sitl import SENSORS, autopilot_profile
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import scenario_names

SEED_SCENARIOS = ("single-static", "head-on", "line-of-obstacles", "moving-head-on", "gap-1m", "behind-goal",
                  "over-line-3d", "under-tall-3d")


def flights(scenarios: list[str], seeds: int, first_seed: int = 0) -> list[tuple[str, int | None]]:
    """(scenario, seed): the fixed ones once, random-dense over `seeds` seeds from first_seed (forest-fast
    where named)."""
    out: list[tuple[str, int | None]] = []
    for s in scenarios:
        out += [(s, k) for k in range(first_seed, first_seed + seeds)] if s in SEEDED else [(s, None)]
    return out


def fly_one(profile: str, sensors: str, planner: str, scenario: str, seed: int | None,
            hull_m: float) -> dict[str, Any]:
    name, _, preset = planner.partition(":")
    t0 = time.perf_counter()
    with autopilot_profile(profile):
        ev = evaluate(name, scenario, sim="sitl", seed=seed, preset=preset or None, sensors=sensors)
    m = ev.result.metrics
    return {"profile": profile, "sensors": sensors, "planner": planner, "scenario": scenario, "seed": seed,
            "reached": m.reached_goal, "collided": m.collided, "time_s": m.path_time_s,
            "closest_m": m.closest_approach_m, "hull_clearance_m": m.closest_approach_m - hull_m,
            "wall_s": time.perf_counter() - t0}


def _fly_job(job: tuple[str, str, str, str, int | None, float]) -> dict[str, Any]:
    return fly_one(*job)


def summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (profile, sensors, planner); the mean time over the flights that every variant of the planner
    reached, so the variants' times are over the same courses."""
    out = []
    for key in sorted({(r["profile"], r["sensors"], r["planner"]) for r in rows}):
        group = [r for r in rows if (r["profile"], r["sensors"], r["planner"]) == key]
        same = [r for r in rows if r["planner"] == key[2]]
        courses = {(r["scenario"], r["seed"]) for r in same}
        common = {c for c in courses if all(r["reached"] for r in same if (r["scenario"], r["seed"]) == c)}
        times = [r["time_s"] for r in group if (r["scenario"], r["seed"]) in common]
        out.append({"profile": key[0], "sensors": key[1], "planner": key[2], "flights": len(group),
                    "reached": sum(r["reached"] for r in group), "contacts": sum(r["collided"] for r in group),
                    "random_dense_contact_free": sum(not r["collided"] for r in group
                                                     if r["scenario"] == "random-dense"),
                    "random_dense": sum(r["scenario"] == "random-dense" for r in group),
                    "common_reached": len(common),
                    "mean_time_common_s": sum(times) / len(times) if times else None,
                    "least_hull_clearance_m": min(r["hull_clearance_m"] for r in group)})
    return out


def markdown(rows: list[dict[str, Any]], summ: list[dict[str, Any]], command: str) -> str:
    lines = [f"Command: `{command}`", "",
             "| profile | sensors | planner | flights | reached | contacts | random-dense contact-free | "
             "mean time s (courses all variants reached) | least hull clearance m |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in summ:
        t = "-" if s["mean_time_common_s"] is None else f"{s['mean_time_common_s']:.2f} ({s['common_reached']})"
        lines.append(f"| {s['profile']} | {s['sensors']} | {s['planner']} | {s['flights']} | {s['reached']} | "
                     f"{s['contacts']} | {s['random_dense_contact_free']}/{s['random_dense']} | {t} | "
                     f"{s['least_hull_clearance_m']:.3f} |")
    lines += ["", "| profile | sensors | planner | scenario | seed | reached | contact | time s | hull clearance m |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = "-" if r["time_s"] is None else f"{r['time_s']:.2f}"
        seed = "" if r["seed"] is None else r["seed"]
        lines.append(f"| {r['profile']} | {r['sensors']} | {r['planner']} | {r['scenario']} | {seed} | "
                     f"{r['reached']} | {r['collided']} | {t} | {r['hull_clearance_m']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profiles", nargs="+", default=["px4", "ardrone"])
    ap.add_argument("--planners", nargs="+", default=["apf-cc", "apf-cc-3d"])
    ap.add_argument("--sensors", nargs="+", default=["scan"], choices=SENSORS)
    ap.add_argument("--scenarios", nargs="+", default=[*SEED_SCENARIOS, "random-dense"],
                    help="scenario names, or `all`: every shipped one (forest-fast aside)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=1, help="flights at once (worker processes)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", default="bench/profile-sweep-latest.json")
    args = ap.parse_args(argv)
    scenarios = ([s for s in scenario_names() if s != "forest-fast"] if args.scenarios == ["all"]
                 else args.scenarios)
    hull = load_airframe().collision_radius_m
    jobs = [(profile, sensors, planner, scenario, seed, hull)
            # the variants side by side, flight by flight
            for scenario, seed in flights(scenarios, args.seeds, args.first_seed)
            for planner in args.planners for profile in args.profiles for sensors in args.sensors]
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for r in pool.map(_fly_job, jobs):
            rows.append(r)
            print(f"{r['profile']:8s} {r['sensors']:10s} {r['planner']:10s} {r['scenario']:18s} "
                  f"{'' if r['seed'] is None else r['seed']!s:>3s} reached={r['reached']!s:5s} "
                  f"contact={r['collided']!s:5s} time={r['time_s'] or 0:6.2f} "
                  f"clearance={r['hull_clearance_m']:.3f} wall={r['wall_s']:.1f}s", flush=True)
    summ = summary(rows)
    for s in summ:
        print(s)
    command = "python bench/benchmarks/profile_sweep.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = Path(args.json)
    out.write_text(json.dumps({"command": command, "summary": summ, "flights": rows}, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(rows, summ, command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
