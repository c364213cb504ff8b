"""The shipped model's evaluation and model card: `python -m companion.learning.card`.

Flies the model on every seed scenario and on random-dense seeds in the fast harness, and (unless
--no-sitl) on every scenario and a few random-dense seeds in SITL, then writes the Markdown card
beside the model with the training facts from the run's history.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import torch

from companion.eval.evaluate import evaluate
from companion.learning.train import N_VALIDATE_WORLDS, TrainConfig, load_train_config
from companion.planning.gnn import GnnModel, load_model
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import scenario_names


def _row(ev: Any) -> dict[str, Any]:
    m = ev.result.metrics
    return {"scenario": ev.scenario.name, "seed": ev.scenario.seed, "reached": m.reached_goal, "collided": m.collided,
            "time_s": m.path_time_s if m.reached_goal else None, "closest_m": m.closest_approach_m,
            "path_m": m.path_length_m}


def run_evaluations(model: str, seeds: int, sitl: bool, sitl_seeds: int) -> dict[str, Any]:
    out: dict[str, Any] = {"kinematic": [], "kinematic_random": [], "sitl": [], "sitl_random": []}
    names = [n for n in scenario_names() if n != "random-dense"]
    for name in names:
        out["kinematic"].append(_row(evaluate("gnn", name, model=model)))
    for seed in range(seeds):
        out["kinematic_random"].append(_row(evaluate("gnn", "random-dense", seed=seed, model=model)))
    if sitl:
        for name in names:
            out["sitl"].append(_row(evaluate("gnn", name, sim="sitl", model=model)))
        for seed in range(sitl_seeds):
            out["sitl_random"].append(_row(evaluate("gnn", "random-dense", sim="sitl", seed=seed, model=model)))
    return out


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| scenario | seed | outcome | time (s) | closest approach (m) | path (m) |", "|---|---|---|---|---|---|"]
    for r in rows:
        outcome = "goal" if r["reached"] else "collision" if r["collided"] else "time out"
        t = f"{r['time_s']:.1f}" if r["time_s"] is not None else "-"
        ca = f"{r['closest_m']:.2f}" if r["closest_m"] is not None else "-"
        lines.append(f"| {r['scenario']} | {r['seed'] if r['seed'] is not None else ''} | {outcome} | {t} | {ca} "
                     f"| {r['path_m']:.1f} |")
    return lines


def _rate(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "not run"
    ok = sum(r["reached"] and not r["collided"] for r in rows)
    hit = sum(r["collided"] for r in rows)
    return f"{ok}/{len(rows)} reached the goal ({100 * ok / len(rows):.0f}%), {hit} collided"


def _trained_on(model: GnnModel, cfg: TrainConfig, hardware: str) -> str:
    """Where the run flew, from the model's own record (older models: the hardware given here, the CPU)."""
    hw = str(model.meta.get("hardware", hardware))
    device = str(model.meta.get("device", "cpu"))
    if device == "cpu":
        return (f"{hw}, on the CPU. No GPU was available to this run, so it was trained within what the CPU "
                f"allows: a population of {cfg.ga.population} with {cfg.ga.parents} parents (the thesis's "
                f"2000 / 400 are the config defaults) and {cfg.sim.episode_s:g} s episodes.")
    return f"{hw}; members flown on {device}: a population of {cfg.ga.population}, {cfg.sim.episode_s:g} s episodes."


def write_card(model_path: Path, train_dir: Path, config: Path, evals: dict[str, Any], bench: dict[str, Any] | None,
               hardware: str, out: Path, history_path: Path | None = None, notes: Path | None = None) -> None:
    """The Markdown card from the model file, its training config and history, the evaluation rows and
    a bench run; `notes` (hand-written: how the model was chosen, departures) is appended verbatim."""
    model = load_model(model_path)
    a = model.arch
    cfg = load_train_config(config)
    af = load_airframe(model.airframe)
    history = json.loads((history_path or train_dir / "history.json").read_text())
    wall = sum(h["wall_s"] for h in history)
    steps = sum(h["member_steps"] for h in history)
    stopped = (f" of the configured {cfg.generations} (the run was stopped there)"
               if len(history) < cfg.generations else "")
    lines = [f"# Model card: {model_path.name}", "",
             "The GNN planner of the thesis (\"Genetic Neural Network Method\"): a small CNN over the last "
             f"{a.history} deformable-virtual-zone images, evolved by the thesis's genetic algorithm in the "
             "vectorised simulator (`companion/learning/`), flown by `companion run` and "
             "`companion evaluate --planner gnn`.",
             "", "## Model", "",
             f"- DVZ grid: {a.n_theta} x {a.n_phi} ({360 / a.n_theta:g} degrees), heading frame; DVZ parameters "
             f"{model.dvz}",
             f"- Architecture: block-max pool to {a.pool_phi} x {a.pool_theta}; conv 3x3 "
             f"{a.history}->{a.conv_channels} (circular in azimuth), ReLU, max-pool 2; fc {a.features}+9 -> "
             f"{a.hidden} tanh -> 3 tanh",
             "- Extra inputs: goal direction and distance, velocity (heading frame), roll and pitch",
             f"- Outputs: body roll rate, pitch rate (x {af.max_body_rate_rad_s:g} rad/s), climb rate "
             f"(x {af.max_vz_mps:g} m/s, the airframe's max vz), at {model.control_hz:g} Hz",
             f"- Parameters: {a.n_params}", f"- Airframe: {model.airframe}", "",
             "## Training", "",
             f"- Config: `{config}` (command: `companion train --config {config} --out {train_dir}`)",
             f"- Generations: {len(history)}{stopped}; selected: generation {model.meta.get('generation')} "
             f"(best validation fitness {float(model.meta.get('val_fitness', 0.0)):.4g}, "  # type: ignore[arg-type]
             f"{100 * float(model.meta.get('val_arrived', 0.0)):.0f}% of {N_VALIDATE_WORLDS} validation "  # type: ignore[arg-type]
             "worlds reached)",
             f"- Wall time: {wall / 60:.1f} min, {steps:,} member-steps ({steps / max(wall, 1e-9):,.0f} per second)",
             f"- Hardware: {_trained_on(model, cfg, hardware)}",
             "", f"![fitness curve]({model_path.stem}-fitness.png)", "",
             "## Evaluation", "",
             f"Fast harness (`--sim kinematic`), random-dense seeds: {_rate(evals['kinematic_random'])}.", "",
             *_table(evals["kinematic"]), "",
             f"SITL (`--sim sitl`, hil_bridge PyBullet, perception from the bridge's 3-D scanner over Zenoh): "
             f"{_rate(evals['sitl'])} on the seed scenarios; random-dense: {_rate(evals['sitl_random'])}.", "",
             *(_table(evals["sitl"] + evals["sitl_random"]) if evals["sitl"] else ["(not run)"]), ""]
    if bench:
        i, t = bench["inference"], bench["training"]
        lines += ["## Benchmarks (`companion bench gnn`, one run, same machine)", "",
                  f"- Inference per tick, one core: 72 x 36 p50 {i['72x36']['p50_ms']:.3f} ms / p99 "
                  f"{i['72x36']['p99_ms']:.3f} ms; 360 x 180 p50 {i['360x180']['p50_ms']:.2f} ms / p99 "
                  f"{i['360x180']['p99_ms']:.2f} ms",
                  f"- Training throughput at 72 x 36: {t['vectorised']['member_steps_per_s']:,.0f} member-steps/s "
                  f"vectorised vs {t['pybullet_one_member']['member_steps_per_s']:,.0f} stepping hil_bridge's "
                  f"PyBullet world one member at a time: {t['speed_up']:.1f}x", ""]
    if notes is not None and notes.is_file():
        lines.append(notes.read_text().rstrip("\n"))
    out.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="models/gnn-72x36.pt")
    ap.add_argument("--train-dir", default="out/train-72x36")
    ap.add_argument("--config", default="models/train-72x36.toml")
    ap.add_argument("--history", help="the run's history.json (default: TRAIN_DIR/history.json, else the model's copy)")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--sitl-seeds", type=int, default=5)
    ap.add_argument("--no-sitl", action="store_true")
    ap.add_argument("--bench", help="a `companion bench gnn --json` file to quote")
    ap.add_argument("--json", default="models/gnn-72x36-eval.json")
    ap.add_argument("--out", default="models/gnn-72x36.md")
    ap.add_argument("--notes", help="hand-written section appended to the card (default MODEL-notes.md)")
    args = ap.parse_args(argv)
    evals = run_evaluations(args.model, args.seeds, not args.no_sitl, args.sitl_seeds)
    Path(args.json).write_text(json.dumps(evals, indent=1) + "\n")
    bench = json.loads(Path(args.bench).read_text()) if args.bench else None
    hw = f"{os.cpu_count()} CPU cores ({platform.processor() or platform.machine()}), torch {torch.__version__}"
    history = Path(args.history) if args.history else Path(args.train_dir) / "history.json"
    if not history.is_file():
        history = Path(args.model).with_name(Path(args.model).stem + "-history.json")
    notes = Path(args.notes) if args.notes else Path(args.model).with_name(Path(args.model).stem + "-notes.md")
    write_card(Path(args.model), Path(args.train_dir), Path(args.config), evals, bench, hw, Path(args.out), history,
               notes)
    print(f"wrote {args.out}: kinematic random-dense {_rate(evals['kinematic_random'])}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
