"""`companion train`: evolve the GNN planner."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from companion.core.extras import require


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


def add_train(sub: Any) -> None:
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
