"""`companion bench`: the planner, GNN and depth-camera benchmarks."""

from __future__ import annotations

import argparse
from typing import Any

from companion.commands.output import write_json
from companion.core.extras import require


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
        write_json(data, args.json)
        if args.json != "-":
            print(text)
    else:
        print(text)
    return 0


def add_bench(sub: Any) -> None:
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
