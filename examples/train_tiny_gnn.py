"""Train a tiny GNN population for a couple of generations, then fly the result in the fast harness.

    python examples/train_tiny_gnn.py [--out out/tiny-gnn] [--generations 2]

The same code path as `companion train` (a population of 20 instead of 2000, 1 s episodes), so it runs
in seconds; the shipped model came from models/train-72x36.toml.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from companion.eval.harness import HarnessConfig, fly
from companion.learning.ga import GaConfig
from companion.learning.sim import SimConfig
from companion.learning.train import load_train_config, train
from companion.planning.gnn_planner import GnnPlanner
from companion.world.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/tiny-gnn")
    ap.add_argument("--generations", type=int, default=2)
    args = ap.parse_args()
    cfg = replace(load_train_config(None), generations=args.generations, worlds_per_generation=1,
                  ga=GaConfig(population=20, parents=4, children_per_pair=10), sim=SimConfig(episode_s=1.0))
    history = train(cfg.validate(), args.out, quiet=True, overwrite=True)   # a demo: rerun freely
    print(f"{len(history)} generations, best fitness {history[-1]['best']:.4g}")
    planner = GnnPlanner.from_file(Path(args.out) / "best.pt")
    res = fly(load_scenario("single-static"), planner, HarnessConfig(max_time_s=3.0))
    m = res.metrics
    print(f"flew single-static for {res.sim_s:.1f} s: reached={m.reached_goal} collided={m.collided}")


if __name__ == "__main__":
    main()
