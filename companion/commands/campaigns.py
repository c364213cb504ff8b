"""The subcommands that fly many flights: compare, reproduce (the thesis's cases), tune and fleet."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from companion.commands.output import write_json
from companion.core.progress import bar
from companion.planning import planner_choices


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
        write_json(rows, args.json)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    """Every planner x every scenario (x seeds): docs/comparison.md, its JSON and figures."""
    from companion.eval.compare import DEFAULT_PLANNERS, CompareConfig, compare
    from companion.eval.compare_report import write_report

    planners = tuple(args.planners or DEFAULT_PLANNERS) + (("gnn",) if args.gnn else ())
    cfg = CompareConfig(sim=args.sim, seeds=args.seeds, planners=planners, scenarios=tuple(args.scenarios or ()),
                        densities=tuple(args.densities), jobs=args.jobs or CompareConfig().jobs,
                        max_time_s=args.max_time, quiet=args.quiet, ray_address=args.ray_address,
                        sensors=args.sensors, airframe=args.airframe, cruise_speed_mps=args.cruise_speed)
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
    parts += [" ".join(["--densities", *(f"{d:g}" for d in args.densities)])]
    parts += [f"--max-time {args.max_time:g}"] if args.max_time else []
    parts += [f"--airframe {args.airframe}"] if args.airframe != "ardrone2-indoor" else []
    parts += [f"--cruise-speed {args.cruise_speed:g}"] if args.cruise_speed else []
    parts += [f"--out {args.out}"]
    return " ".join(parts)


def add_compare(sub: Any) -> None:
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
    co.add_argument("--airframe", default="ardrone2-indoor",
                    help="--sim kinematic: the vehicle flown (default ardrone2-indoor; ardrone2-outdoor tilts 20 deg)")
    co.add_argument("--cruise-speed", type=float, default=None, metavar="MPS",
                    help="--sim kinematic: every planner's cruise speed (default: the airframe's)")
    co.add_argument("--out", default="docs/comparison.md", help="markdown path; JSON and PNGs go beside it")
    co.add_argument("--quiet", action="store_true", help="no progress bar")
    co.set_defaults(func=_cmd_compare)


def add_reproduce(sub: Any) -> None:
    rp = sub.add_parser("reproduce", help="fly the thesis's reported cases; table ours beside theirs")
    rp.add_argument("--markdown", metavar="FILE", help="also write the table to FILE")
    rp.add_argument("--json", metavar="FILE|-", help="write the cases as JSON to FILE, or to stdout with -")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.set_defaults(func=_cmd_reproduce)


def add_tune(sub: Any) -> None:
    from companion.eval.tune import add_subcommand

    add_subcommand(sub)


def add_fleet(sub: Any) -> None:
    from companion.config import PlannerConfig
    from companion.eval.fleet_cli import add_subcommand

    add_subcommand(sub, [n for n in planner_choices() if n != "gnn"], PlannerConfig().name)
