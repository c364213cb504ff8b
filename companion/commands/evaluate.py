"""`companion evaluate`: fly one scenario (or a k x eta sweep) and report its metrics."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from companion.commands.output import write_json
from companion.core.extras import require
from companion.core.progress import flight_bar
from companion.planning import all_param_names, all_preset_names, planner_choices
from companion.planning.cruise import SETPOINT_MODES
from companion.world.scenario import load_scenario, scenario_names


def _param(spec: str) -> tuple[str, float]:
    name, sep, val = spec.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{spec!r} must look like NAME=VALUE")
    if name not in all_param_names():
        raise argparse.ArgumentTypeError(f"unknown parameter {name!r}; known: {', '.join(all_param_names())}")
    try:
        return name, float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{spec!r}: VALUE must be a number") from None


def _summary(d: dict[str, Any]) -> str:
    outcome = "reached goal" if d["reached_goal"] else "COLLIDED" if d["collided"] else "did not reach goal"
    t = d["path_time_s"] if d["reached_goal"] else d["lifetime_s"] if d["collided"] else None
    ca = d["closest_approach_m"]
    parts = [f"{d['planner']} on {d['scenario']} ({d['sim']}): {outcome}",
             f"time {t:.2f} s" if t is not None else "time -",
             f"closest approach {ca:.3f} m (centre to an obstacle's surface)" if ca is not None
             else "closest approach -",
             f"mean curvature {d['mean_curvature']:.3e} m", f"path {d['path_length_m']:.2f} m",
             f"planner {d['compute_us_mean']:.0f} us mean / {d['compute_us_p99']:.0f} us p99"
             if d["compute_us_mean"] is not None else "planner -",
             f"real-time factor {d['real_time_factor']:.0f}x" if d.get("real_time_factor") else ""]
    return ", ".join(p for p in parts if p)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from companion.eval.evaluate import evaluate, format_sweep, sweep

    if args.plot:
        require("evaluate --plot", "plot")
    if args.planner == "gnn":
        require("--planner gnn", "gnn")
    if args.sim == "sitl":
        require("evaluate --sim sitl (hil-bridge)", "sim")
    from companion.eval.harness import HarnessConfig  # evaluate's own: `companion run` starts without it

    overrides = dict(p for group in (args.param or []) for p in group)
    mode = args.setpoint_mode or ("position" if args.sweep else "cruise")
    harness = HarnessConfig(planner_hz=args.planner_hz, setpoint_mode=mode, airframe=args.airframe,
                            max_time_s=args.max_time, cruise_speed_mps=args.cruise_speed,
                            piece_m=None if args.sweep else HarnessConfig().piece_m)   # the sweep: as the thesis
    if args.sweep:
        data = sweep(args.planner, args.scenario or "single-static", args.sweep, preset=args.preset,
                     overrides=overrides, harness=harness)
        print(format_sweep(data), file=sys.stderr if args.json == "-" else sys.stdout)   # `--json -`: JSON only
        if args.json:
            write_json(data, args.json)
        return 0 if data["equal_ratio_identical"] else 1
    if not args.scenario:
        raise ValueError("--scenario is required (known: " + ", ".join(scenario_names()) + ")")
    limit_s = args.max_time or load_scenario(args.scenario, args.seed).max_time_s
    from companion.eval.sitl import autopilot_profile  # --autopilot-profile: the SITL bridge's (default px4)

    if args.autopilot_profile and args.sim != "sitl":
        raise ValueError("--autopilot-profile is the SITL bridge's: it needs --sim sitl")

    with autopilot_profile(args.autopilot_profile), \
            flight_bar(limit_s, f"{args.planner} on {args.scenario} ({args.sim})", args.quiet) as seen:
        ev = evaluate(args.planner, args.scenario, sim=args.sim, seed=args.seed, preset=args.preset,
                      overrides=overrides, harness=harness, model=args.model, grid=args.grid, progress=seen,
                      sensors=args.sensors)
    out = ev.as_json()
    if args.plot:
        from companion.eval.plot import plot_flight

        plot_flight(ev.scenario, ev.result, ev.planner, args.plot)
    # `--json -`: stdout is exactly design.md's one JSON object (the summary goes to stderr); otherwise
    # stdout is the short human summary
    said = sys.stderr if args.json == "-" else sys.stdout
    if args.json:
        write_json(out, args.json)
    print(_summary(out), file=said)
    if args.json and args.json != "-":
        print(f"JSON written to {args.json}", file=said)
    if args.plot:
        print(f"plot written to {args.plot}", file=said)
    return 0


def add_evaluate(sub: Any) -> None:
    ev = sub.add_parser("evaluate", help="fly a scenario and report its metrics",
                        description="Fly one scenario (or a k x eta sweep): a short summary, or design.md's "
                                    "JSON with --json FILE|-.")
    from companion.config import PlannerConfig
    from companion.eval.sitl import SENSORS

    ev.add_argument("--planner", default=PlannerConfig().name, choices=planner_choices(),
                    help=f"the planner (default {PlannerConfig().name}, the service's: apf-cc, or apf-cc-3d in a "
                         "3-D scenario)")
    ev.add_argument("--model", metavar="FILE.pt", help="gnn: the trained model (default: the shipped one, gnn-72x36)")
    ev.add_argument("--grid", metavar="NxM", help="gnn: the DVZ grid the model must have (default 72x36)")
    ev.add_argument("--scenario", help=f"one of {', '.join(scenario_names())}, or a .toml path")
    ev.add_argument("--sim", default="kinematic", choices=["kinematic", "sitl"],
                    help="kinematic: the fast harness (default); sitl: hil-bridge and the service in lockstep")
    ev.add_argument("--sensors", default="scan", choices=list(SENSORS),
                    help="--sim sitl: what the vehicle carries: scan, the bridge's 360-degree scanner (default); "
                         "depth, its forward depth camera alone (ROS 2 images on Zenoh); depth+scan, both")
    ev.add_argument("--seed", type=int, default=None, help="seed for generated scenarios (random-dense)")
    ev.add_argument("--preset", choices=all_preset_names(),
                    help="a named parameter set (the thesis's; 'indoor' for bendyruler and px4-cp)")
    ev.add_argument("--param", type=_param, nargs="+", action="append", metavar="NAME=VALUE",
                    help=f"planner parameter override; names: {', '.join(all_param_names())} (A sets k = A * eta)")
    ev.add_argument("--json", metavar="FILE|-", help="write the JSON to FILE, or to stdout with -")
    ev.add_argument("--plot", metavar="FILE.png", help="write a plot of the flight")
    ev.add_argument("--sweep", nargs="+", metavar="NAME=V1,V2", help="k=... eta=...: the thesis's tables")
    ev.add_argument("--planner-hz", type=float, default=240.0, help="planner tick rate (default 240)")
    ev.add_argument("--setpoint-mode", default=None, choices=SETPOINT_MODES,
                    help="cruise (the default): the planner's direction at a speed that can always stop short "
                         "of the obstacles; position (the default of --sweep, as the thesis), position+velocity, "
                         "velocity: the thesis's setpoints")
    ev.add_argument("--cruise-speed", type=float, default=None, metavar="MPS",
                    help="cruise speed in m/s (default: the airframe's cruise_speed_mps)")
    ev.add_argument("--airframe", default="ardrone2-indoor", help="airframe preset (default ardrone2-indoor)")
    ev.add_argument("--autopilot-profile", metavar="NAME", help="--sim sitl: the bridge's autopilot, px4 (default), "
                    "ardupilot or ardrone")
    ev.add_argument("--max-time", type=float, default=None, help="override the scenario's time limit (s)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=_cmd_evaluate)
