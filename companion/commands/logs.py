"""`companion replay` and `companion report`: a flight log read back, its setpoints rerun or its HTML report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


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


def add_replay(sub: Any) -> None:
    rl = sub.add_parser("replay", help="rerun the planner over a flight log and compare setpoints to the bit")
    rl.add_argument("log", help="a flight log the service wrote (log.path), e.g. out/flight.jsonl")
    rl.add_argument("--mcap", metavar="OUT.mcap", help="also write the flight as MCAP for Foxglove (pose, path, "
                    "tracked obstacles, setpoints, the planner's direction, the goal, events; the review extra)")
    rl.set_defaults(func=_cmd_replay)


def add_report(sub: Any) -> None:
    rp = sub.add_parser("report", help="one flight's report from its flight log (an HTML page)",
                        description="Top and side views with altitude as colour, speed and clearance against time, "
                                    "the timeline of what the service was doing, the planner's cost per tick and "
                                    "a summary, in one self-contained HTML file (the plot extra).")
    rp.add_argument("log", help="a flight log the service wrote (log.path), e.g. out/flight.jsonl")
    rp.add_argument("--out", metavar="FILE.html", help="where to write it (default: the log's path with .html)")
    rp.set_defaults(func=_cmd_report)
