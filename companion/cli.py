"""The `companion` command line: run (the service), evaluate, compare, fleet, reproduce, replay, report, tune,
train, bench. `companion COMMAND --help` shows each one's options and examples.

Errors are one line on stderr and exit status 2 (a missing extra names the one to install); Ctrl-C is
one line and status 130. Long commands draw a progress bar on a terminal (not when piped, nor with --quiet).
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion import __version__
from companion.core.extras import DIST, require
from companion.core.progress import bar, flight_bar
from companion.planning import ParamError, all_param_names, all_preset_names, planner_choices
from companion.planning.cruise import SETPOINT_MODES
from companion.world.scenario import ScenarioError, load_scenario, scenario_names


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


def _write_json(obj: Any, dest: str) -> None:
    text = json.dumps(obj, allow_nan=False)
    if dest == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        Path(dest).write_text(text + "\n")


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
            _write_json(data, args.json)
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
        _write_json(out, args.json)
    print(_summary(out), file=said)
    if args.json and args.json != "-":
        print(f"JSON written to {args.json}", file=said)
    if args.plot:
        print(f"plot written to {args.plot}", file=said)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import signal

    from companion.config import load_service_config
    from companion.core.compat import run_on
    from companion.service import Service
    from companion.service.journal import setup_logging

    overrides: dict[str, Any] = {"goal_m": tuple(args.goal) if args.goal else None, "lockstep": args.lockstep}
    if args.url:
        overrides["mavlink.url"] = args.url
    if args.planner:
        overrides["planner.name"] = args.planner
    if args.auto_engage:
        overrides["engage.auto"] = True
    if args.foxglove is not None:
        overrides["log.foxglove_port"] = args.foxglove
    cfg = load_service_config(args.config, **overrides)
    if args.check:                       # every check the run makes and its planner (a gnn model), without a link
        from companion.config import check_for_run
        from companion.planning import make_planner, resolve_planner

        setup_logging(logging.WARNING)   # what the run would warn about (a key file others can read)
        check_for_run(cfg)
        p = cfg.planner
        make_planner(resolve_planner(p.name, 2), p.preset or None, dict(p.params) or None, p.model or None,
                     p.grid or None)
        print(f"config OK: {cfg.vehicle} on {cfg.mavlink.url}, planner {_planner_said(p.name)}, log {cfg.log.path}")
        return 0
    setup_logging(logging.INFO)          # journald's format under systemd, timestamps on a terminal

    async def main() -> None:
        svc = await Service.create(cfg)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        logging.getLogger("companion").info("%s on %s, planner %s%s (version %s)", cfg.vehicle, cfg.mavlink.url,
                                            _planner_said(cfg.planner.name), ", lockstep" if cfg.lockstep else "",
                                            __version__)
        await svc.run(stop)

    run_on(main(), Service.loop_factory(cfg))
    return 0


def _planner_said(name: str) -> str:
    """The planner as the service will fly it: `auto` named with what it starts as and may become."""
    from companion.planning import AUTO, BY_DATA

    return f"{BY_DATA[2]} (auto: {BY_DATA[3]} once 3-D range data is heard)" if name == AUTO else name


def _cmd_replay(args: argparse.Namespace) -> int:
    from companion.service.flightlog import replay

    if args.mcap:
        from companion.telemetry.foxglove_scene import export

        print(f"wrote {args.mcap}: {export(args.log, args.mcap)} records for Foxglove")
    n, bad = replay(args.log)
    print(f"replayed {n} ticks: {n - bad} identical, {bad} different")
    return 0 if bad == 0 and n > 0 else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from companion.eval.report import write_report

    out = args.out or str(Path(args.log).with_suffix(".html"))
    summ = write_report(args.log, out)
    clear = summ["least_clearance_m"]
    print(f"report written to {out}: {summ['duration_s']:.1f} s, {summ['distance_m']:.1f} m flown, least clearance "
          f"{'-' if clear is None else f'{clear:.2f} m'} to a tracked surface")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "planner":
        from companion.bench import bench_planner, format_planner_bench

        data = bench_planner(ticks=args.ticks, seed=args.seed, flights=args.flights)
        text = format_planner_bench(data)
    elif args.what == "depth":
        require("bench depth", "ros2")
        from companion.bench import bench_depth, format_depth_bench

        data = bench_depth(frames=args.ticks, seed=args.seed)
        text = format_depth_bench(data)
    else:
        require("bench gnn", "gnn", "sim")     # the network, and PyBullet for the training-speed comparison
        from companion.learning.bench import bench_gnn, format_gnn_bench

        data = bench_gnn(seed=args.seed, device=args.device or "cpu")
        text = format_gnn_bench(data)
    if args.json:
        _write_json(data, args.json)
        if args.json != "-":
            print(text)
    else:
        print(text)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    # the network and simulator, fitness.png each generation, and Ray for --ray-address: all named at once
    require("companion train", "gnn", "plot", *(["ray"] if args.ray_address else []))
    from companion.learning.train import load_train_config, train

    cfg = load_train_config(args.config, generations=args.generations, seed=args.seed, ray_address=args.ray_address,
                            device=args.device)
    hist = train(cfg, args.out, resume=args.resume, quiet=args.quiet, overwrite=args.overwrite)
    last = hist[-1] if hist else None
    if last is not None:
        print(f"{len(hist)} generations; last best {last['best']:.4g}, validation {last['val_fitness']:.4g} "
              f"({100 * last['val_arrived']:.0f}% home); model {Path(args.out) / 'best.pt'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from companion.eval.reproduce import markdown_table, run_case, thesis_cases

    cases = thesis_cases()
    rows = []
    with bar(len(cases), "reproduce", "case", args.quiet) as b:
        for c in cases:
            b.set_postfix_str(c.id)
            rows.append(run_case(c))
            b.update()
    table = markdown_table(cases, rows)
    print(table, file=sys.stderr if args.json == "-" else sys.stdout)     # `--json -`: stdout is the JSON alone
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    if args.json:
        _write_json(rows, args.json)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    """Every planner x every scenario (x seeds): docs/comparison.md, its JSON and figures."""
    from companion.eval.compare import DEFAULT_PLANNERS, CompareConfig, compare
    from companion.eval.compare_report import write_report

    planners = tuple(args.planners or DEFAULT_PLANNERS) + (("gnn",) if args.gnn else ())
    cfg = CompareConfig(sim=args.sim, seeds=args.seeds, planners=planners, scenarios=tuple(args.scenarios or ()),
                        densities=tuple(args.densities), jobs=args.jobs or CompareConfig().jobs,
                        max_time_s=args.max_time, quiet=args.quiet, ray_address=args.ray_address,
                        sensors=args.sensors)
    result = compare(cfg)
    paths = write_report(result, args.out, _compare_command(args))
    print(f"{result['flights_flown']} flights in {result['wall_s']:.0f} s; wrote {paths[0]}, {paths[1]} "
          f"and {len(paths) - 2} figures")
    return 0


def _compare_command(args: argparse.Namespace) -> str:
    """The command line that regenerates this comparison (written into the markdown)."""
    parts = ["companion compare", f"--sim {args.sim}", f"--seeds {args.seeds}"]
    parts += [f"--sensors {args.sensors}"] if args.sensors != "scan" else []
    parts += [f"--planners {' '.join(args.planners)}"] if args.planners else []
    parts += ["--gnn"] if args.gnn else []
    parts += [f"--scenarios {' '.join(args.scenarios)}"] if args.scenarios else []
    parts += [f"--densities {' '.join(f'{d:g}' for d in args.densities)}"]
    parts += [f"--max-time {args.max_time:g}"] if args.max_time else []
    parts += [f"--out {args.out}"]
    return " ".join(parts)


def _add_compare(sub: Any) -> None:
    from companion.eval.compare import DEFAULT_DENSITIES, DEFAULT_PLANNERS
    from companion.eval.sitl import SENSORS

    co = sub.add_parser("compare", help="every planner x every scenario x seeds: docs/comparison.md",
                        description="Fly every planner on every scenario (generated ones over --seeds seeds) and "
                                    "write the comparison (markdown, JSON, figures).")
    co.add_argument("--sim", default="kinematic", choices=["kinematic", "sitl"],
                    help="kinematic: the fast harness (default); sitl: hil-bridge and the service in lockstep")
    co.add_argument("--sensors", default="scan", choices=list(SENSORS),
                    help="--sim sitl: what each vehicle carries: scan, the bridge's 360-degree scanner (default); "
                         "depth, its forward depth camera alone; depth+scan, both")
    co.add_argument("--seeds", type=int, default=10, help="seeds of random-dense and forest-fast (default 10)")
    co.add_argument("--planners", nargs="+", metavar="NAME[:PRESET]",
                    help=f"default: {' '.join(DEFAULT_PLANNERS)}")
    co.add_argument("--gnn", action="store_true", help="add the gnn planner (slow)")
    co.add_argument("--scenarios", nargs="+", metavar="S", help="default: every shipped scenario")
    co.add_argument("--densities", type=float, nargs="*", default=list(DEFAULT_DENSITIES), metavar="X",
                    help="random-dense obstacle-count multiples for the density sweep (none: no sweep)")
    co.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    co.add_argument("--ray-address", default="", metavar="ADDR",
                    help="fly on a Ray cluster's workers instead (ADDR as `ray start` prints it; the ray extra)")
    co.add_argument("--max-time", type=float, default=None, help="cap every flight's time limit (s)")
    co.add_argument("--out", default="docs/comparison.md", help="markdown path; JSON and PNGs go beside it")
    co.add_argument("--quiet", action="store_true", help="no progress bar")
    co.set_defaults(func=_cmd_compare)


def _add_evaluate(sub: Any) -> None:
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


def _add_reproduce(sub: Any) -> None:
    rp = sub.add_parser("reproduce", help="fly the thesis's reported cases; table ours beside theirs")
    rp.add_argument("--markdown", metavar="FILE", help="also write the table to FILE")
    rp.add_argument("--json", metavar="FILE|-", help="write the cases as JSON to FILE, or to stdout with -")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.set_defaults(func=_cmd_reproduce)


def _add_run(sub: Any) -> None:
    from companion.config import PlannerConfig

    ru = sub.add_parser("run", help="the companion service (MAVLink, planner, failsafes)")
    ru.add_argument("--config", help="service TOML (example: deploy/companion.toml)")
    ru.add_argument("--url", help="MAVLink URL, e.g. udpin:127.0.0.1:14540, tcp:127.0.0.1:5760, /dev/ttyAMA0:921600")
    ru.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="goal: x east and y north of the autopilot's local origin (m), z above home (goal_frame)")
    ru.add_argument("--planner", choices=planner_choices(), help="override the config's planner.name (default "
                    f"{PlannerConfig().name}: apf-cc on planar range data, apf-cc-3d once 3-D data is heard)")
    ru.add_argument("--lockstep", action="store_true", default=None, help="SITL: tick on each state message")
    ru.add_argument("--auto-engage", action="store_true", help="SITL: arm, take off and switch mode ourselves")
    ru.add_argument("--check", action="store_true", help="validate the config and load its planner, then exit")
    ru.add_argument("--foxglove", type=int, metavar="PORT", help="serve the flight live to Foxglove on this port "
                    "(log.foxglove_port; on log.foxglove_host, 127.0.0.1 by default; the review extra)")
    ru.set_defaults(func=_cmd_run)


def _add_replay(sub: Any) -> None:
    rl = sub.add_parser("replay", help="rerun the planner over a flight log and compare setpoints to the bit")
    rl.add_argument("log", help="a flight log the service wrote (log.path), e.g. out/flight.jsonl")
    rl.add_argument("--mcap", metavar="OUT.mcap", help="also write the flight as MCAP for Foxglove (pose, path, "
                    "tracked obstacles, setpoints, the planner's direction, the goal, events; the review extra)")
    rl.set_defaults(func=_cmd_replay)


def _add_report(sub: Any) -> None:
    rp = sub.add_parser("report", help="one flight's report from its flight log (an HTML page)",
                        description="Top and side views with altitude as colour, speed and clearance against time, "
                                    "the timeline of what the service was doing, the planner's cost per tick and "
                                    "a summary, in one self-contained HTML file (the plot extra).")
    rp.add_argument("log", help="a flight log the service wrote (log.path), e.g. out/flight.jsonl")
    rp.add_argument("--out", metavar="FILE.html", help="where to write it (default: the log's path with .html)")
    rp.set_defaults(func=_cmd_report)


def _add_train(sub: Any) -> None:
    tr = sub.add_parser("train", help="evolve the GNN planner (GA over the vectorised simulator)",
                        description="Train the GNN: a checkpoint every generation, best.pt, history.json, fitness.png.")
    tr.add_argument("--config", help="training TOML (the shipped model's: models/train-72x36.toml)")
    tr.add_argument("--out", default="out/train", help="output directory (default out/train)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    tr.add_argument("--generations", type=int, help="override the config's generation count")
    tr.add_argument("--seed", type=int, help="override the config's seed")
    tr.add_argument("--ray-address", help="spread evaluation over a Ray cluster (needs ray installed)")
    tr.add_argument("--device",
                    help='where members are flown: "auto" (CUDA when present, the default), "cpu", "cuda:N"')
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument("--overwrite", action="store_true", help="start afresh in an --out that holds an earlier run")
    tr.set_defaults(func=_cmd_train)


def _add_bench(sub: Any) -> None:
    be = sub.add_parser("bench", help="benchmarks: planner, gnn, depth")
    be.add_argument("what", choices=["planner", "gnn", "depth"], help="planner: every planner's tick and harness "
                    "speed; gnn: the GNN's inference and the training simulator; depth: one depth-camera frame from "
                    "Zenoh's bytes to tracked obstacles")
    be.add_argument("--json", metavar="FILE|-", help="write the figures as JSON to FILE, or to stdout with -")
    be.add_argument("--ticks", type=int, default=2000, help="timed ticks per case (depth: frames)")
    be.add_argument("--flights", type=int, default=5,
                    help="planner: harness flights per planner; the figure is their median")
    be.add_argument("--seed", type=int, default=0, help="seed of the benchmark's worlds (default 0)")
    be.add_argument("--device", help='gnn: where the training simulator flies ("cpu", the default; "auto", "cuda")')
    be.set_defaults(func=_cmd_bench)


def _add_tune(sub: Any) -> None:
    from companion.eval.tune import add_subcommand

    add_subcommand(sub)


def _add_fleet(sub: Any) -> None:
    from companion.config import PlannerConfig
    from companion.eval.fleet_cli import add_subcommand

    add_subcommand(sub, [n for n in planner_choices() if n != "gnn"], PlannerConfig().name)


# examples at the foot of each subcommand's --help
EXAMPLES: dict[str, tuple[str, ...]] = {
    "run": ("companion run --config /etc/companion/companion.toml --check    # validate, load the planner, exit",
            "companion run --config /etc/companion/companion.toml            # beside PX4 or ArduPilot",
            "companion run --url udpin:127.0.0.1:14540 --goal 0 5 1 --auto-engage --lockstep   # against hil-bridge",
            "companion run --config companion.toml --foxglove 8765   # watch it live: Foxglove, ws://127.0.0.1:8765"),
    "evaluate": ("companion evaluate --scenario line-of-obstacles                 # the fast kinematic harness",
                 "companion evaluate --sim sitl --scenario line-of-obstacles --plot out/demo.png",
                 "companion evaluate --scenario wall-9 --json - | jq .metrics"),
    "compare": ("companion compare --seeds 3 --scenarios wall-9 u-trap --out out/cmp.md",),
    "fleet": ("companion fleet --scenario circle-swap-4",),
    "reproduce": ("companion reproduce --markdown out/thesis.md",),
    "report": ("companion report out/flight.jsonl --out out/flight.html",),
    "replay": ("companion replay /var/log/companion/flight.jsonl",
               "companion replay out/flight.jsonl --mcap out/flight.mcap     # then open it in Foxglove"),
    "tune": ("companion tune --planner apf-cc --seeds 3 --out out/tune",),
    "train": ("companion train --config models/train-72x36.toml --out out/train --generations 5",),
    "bench": ("companion bench planner --json bench/planner.json", "companion bench gnn",
              "companion bench depth --json bench/depth-latest.json"),
}


def _with_examples(parser: argparse.ArgumentParser, examples: tuple[str, ...]) -> None:
    if parser.description:                # the raw formatter keeps the examples' lines; wrap the prose here
        parser.description = textwrap.fill(parser.description, 100)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "examples:\n" + "\n".join(f"  {e}" for e in examples)


# each subcommand's parser, in --help's order (a table: `companion run` builds only its own)
SUBCOMMANDS: dict[str, Callable[[Any], None]] = {
    "evaluate": _add_evaluate, "reproduce": _add_reproduce, "run": _add_run, "replay": _add_replay,
    "report": _add_report,
    "train": _add_train, "bench": _add_bench, "compare": _add_compare, "tune": _add_tune, "fleet": _add_fleet}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line; `only`, a subcommand's name, builds that subcommand alone: the service starts without
    importing (and, with no bytecode cache, compiling) the evaluation modules the other subcommands' options
    come from (about 0.1 s of `companion run`'s start-up)."""
    ap = argparse.ArgumentParser(prog="companion", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"companion {__version__} ({DIST})")
    sub = ap.add_subparsers(dest="command", required=True)
    for name, add in SUBCOMMANDS.items():
        if only is None or name == only:
            add(sub)
            _with_examples(sub.choices[name], EXAMPLES[name])
    return ap


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    args = build_parser(words[0] if words and words[0] in SUBCOMMANDS else None).parse_args(words)
    try:
        code: int = args.func(args)
        return code
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130
    except (ValueError, ScenarioError, ParamError, RuntimeError, TimeoutError) as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:           # a port in use, a serial device that is not there or not ours
        print(f"companion: error: {e.strerror or e} ({e.filename or 'link'})", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
