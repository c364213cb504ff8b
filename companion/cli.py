"""The `companion` command line: run (the service), evaluate, compare, fleet, reproduce, replay, report, tune,
train, bench. `companion COMMAND --help` shows each one's options and examples.

Errors are one line on stderr and exit status 2 (a missing extra names the one to install); Ctrl-C is
one line and status 130. Long commands draw a progress bar on a terminal (not when piped, nor with --quiet).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Callable
from typing import Any

from companion import __version__
from companion.commands.benchmarks import add_bench
from companion.commands.campaigns import add_compare, add_fleet, add_reproduce, add_tune
from companion.commands.evaluate import add_evaluate
from companion.commands.logs import add_replay, add_report
from companion.commands.run import add_run
from companion.commands.train import add_train
from companion.core.extras import DIST
from companion.planning import ParamError
from companion.world.scenario import ScenarioError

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
    "evaluate": add_evaluate, "reproduce": add_reproduce, "run": add_run, "replay": add_replay,
    "report": add_report,
    "train": add_train, "bench": add_bench, "compare": add_compare, "tune": add_tune, "fleet": add_fleet}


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
