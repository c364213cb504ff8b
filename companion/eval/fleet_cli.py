"""`companion fleet`: fly a fleet scenario in the fast harness or in SITL and report (wired by
companion.commands.campaigns)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.eval.fleet import FLEET_HARNESS, FleetConfig, FleetResult, fly_fleet
from companion.planning import make_planner, resolve_planner


def add_subcommand(sub: Any, planners: list[str], default_planner: str) -> None:
    fl = sub.add_parser("fleet", help="fly several vehicles in one world (circle-swap-N, crossing-2, corridor-4)",
                        description="Fly every vehicle of a fleet scenario at once, each with its own planner, "
                                    "sharing state and intent (reciprocal collision cones) unless --no-share. "
                                    "Prints a summary, or the JSON with --json FILE|-.")
    fl.add_argument("--scenario", required=True,
                    help="circle-swap-2, circle-swap-4, circle-swap-8, circle-swap-N (any N), circle-swap-4-pole, "
                         "crossing-2, corridor-4, or a .toml path")
    fl.add_argument("--sim", default="kinematic", choices=["kinematic", "sitl"],
                    help="kinematic: one harness for all (default); sitl: hil-bridge and a service per vehicle")
    fl.add_argument("--planner", default=default_planner, choices=planners,
                    help=f"every vehicle's planner (default {default_planner}, the service's: apf-cc, or apf-cc-3d "
                         "in a 3-D scenario)")
    fl.add_argument("--no-share", action="store_true",
                    help="scan-only: peers are seen as sensed obstacles (velocity from successive positions)")
    fl.add_argument("--json", metavar="FILE|-", help="write the JSON to FILE, or to stdout with -")
    fl.add_argument("--plot", metavar="FILE.png", help="write a top view: every path with time markers")
    fl.add_argument("--seed", type=int, default=None,
                    help="move each start by up to 5 cm, seeded (default: the scenario's exact, symmetric starts)")
    fl.add_argument("--cruise-speed", type=float, default=None, metavar="MPS",
                    help=f"cruise speed in m/s (default {FLEET_HARNESS.cruise_speed_mps:g})")
    fl.add_argument("--max-time", type=float, default=None, help="override the scenario's time limit (s)")
    fl.set_defaults(func=run)


def summary(res: FleetResult, planner: str) -> str:
    n = len(res.names)
    sep = "-" if res.min_separation_m is None else f"{res.min_separation_m:.3f} m"
    mk = "-" if res.makespan_s is None else f"{res.makespan_s:.2f} s"
    lines = [f"{planner} fleet on {res.scenario.name} ({'shared' if res.share else 'scan-only'}, {n} vehicles): "
             f"{sum(res.reached)}/{n} reached, {res.collisions} collisions, min separation {sep}, makespan {mk}, "
             f"real-time factor {res.real_time_factor:.1f}x, {res.tick_us_per_vehicle:.0f} us per vehicle-tick"]
    for name, m in zip(res.names, res.metrics, strict=True):
        outcome = "reached" if m.reached_goal else "COLLIDED" if m.collided else "did not reach"
        t = m.path_time_s if m.reached_goal else m.lifetime_s
        ca = "-" if m.closest_approach_m is None else f"{m.closest_approach_m:.3f} m"
        lines.append(f"  {name}: {outcome}" + (f" at {t:.2f} s" if t is not None else "")
                     + f", path {m.path_length_m:.2f} m, closest approach {ca}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from companion.core.extras import require
    from companion.world.scenario import jittered, load_fleet

    if args.plot:
        require("fleet --plot", "plot")
    sc = load_fleet(args.scenario)
    args.planner = resolve_planner(args.planner, sc.dims)      # auto: by the scenario's data (2-D or 3-D)
    speed = float(args.cruise_speed if args.cruise_speed is not None else FLEET_HARNESS.cruise_speed_mps or 0.0)
    if args.sim == "sitl":
        if args.seed is not None:
            raise ValueError("fleet --sim sitl flies the scenario's own starts: --seed is for --sim kinematic")
        if args.planner == "gnn":
            raise ValueError("fleet: attitude-rate planners (gnn) are not flown in fleets; use a direction planner")
        from companion.eval.fleet_sitl import fly_fleet_sitl

        res = fly_fleet_sitl(args.scenario, args.planner, share=not args.no_share, cruise_speed_mps=speed,
                             max_time_s=args.max_time)
    else:
        if args.seed is not None:
            sc = jittered(sc, args.seed)
        h = replace(FLEET_HARNESS, max_time_s=args.max_time, cruise_speed_mps=speed)
        planners = [make_planner(args.planner) for _ in sc.vehicles]
        res = fly_fleet(sc, planners, FleetConfig(harness=h, share=not args.no_share))
    out = res.as_json(args.sim)
    said = sys.stderr if args.json == "-" else sys.stdout
    if args.json:
        text = json.dumps(out, allow_nan=False)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(text + "\n")
    print(summary(res, args.planner), file=said)
    if args.plot:
        from companion.eval.fleet_plot import plot_fleet

        mode = "shared" if res.share else "scan-only"
        plot_fleet(res, f"{args.planner} fleet on {sc.name} ({mode})", args.plot)
        print(f"plot written to {args.plot}", file=said)
    if args.json and args.json != "-":
        print(f"JSON written to {args.json}", file=said)
    return 0
