"""`companion train`: evolve the GNN with the GA in the vectorised simulator.

One TOML config (sections [ga], [sim], [worlds], [dvz], [gnn] and top-level fields), seeded and
deterministic: generation g's worlds and GA draws come from (seed, g) alone, so `--resume` from the
checkpoint written after every generation continues exactly as an uninterrupted run with the same
runtime settings (threads, workers, compile and device change only float rounding, which can still tip a
selection). Each generation the 10 best members are also flown in a fixed validation set of worlds; the
best of those so far is written as the model (`best.pt`). A JSON history and a fitness-curve PNG are
rewritten every generation.
Evaluation runs in-process by default; with `ray_address` the population's chunks go to a Ray cluster.
`device` ("auto": CUDA when present) says where members are flown; worlds are drawn and the GA runs on
the CPU either way, so a run's worlds and draws are the same on every machine (fitness differs only by
float rounding between devices).
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import torch

from companion.core.fields import Checked, bounded, checked
from companion.core.progress import bar
from companion.core.tomlio import dataclass_from_table, read_toml
from companion.learning.evaluators import Evaluator, make_evaluator, resolve_device
from companion.learning.ga import GaConfig, next_generation
from companion.learning.sim import SimConfig
from companion.perception.dvz import DvzParams
from companion.planning.gnn import GnnArch, GnnModel, Policy, init_genomes
from companion.vehicle.airframe import load_airframe
from companion.world.batch import WorldConfig, sample_worlds

N_VALIDATE_MEMBERS = 10
N_VALIDATE_WORLDS = 8


class TrainError(ValueError):
    """A bad training config or checkpoint; the message names the field or file."""


def _flies_on(device: str) -> bool:
    """Whether the simulator flies on `device`: "auto", or a torch CPU or CUDA device."""
    try:
        return device == "auto" or torch.device(device).type in ("cpu", "cuda")
    except RuntimeError:
        return False


_CPUS = os.cpu_count() or 1


@dataclass(frozen=True, slots=True)
class TrainConfig(Checked):
    """threads and workers: at most 4 x this machine's CPUs."""

    ERROR = TrainError

    seed: int = bounded(0, 0, 2**63 - 1)
    generations: int = bounded(100, 1, 1_000_000)
    worlds_per_generation: int = bounded(3, 1, 10_000)   # every member flies the same worlds in a generation
    chunk_members: int = bounded(500, 1, 10_000_000)     # members per simulator call (bounds memory)
    airframe: str = checked("ardrone2-indoor", parse=lambda name, _: load_airframe(name))
    threads: int = bounded(0, 0, 4 * _CPUS)     # torch threads; 0: torch's default
    workers: int = bounded(0, 0, 4 * _CPUS)     # > 1: evaluate chunks in this many processes (one thread each)
    compile: bool = False             # fuse the DVZ with torch.compile (needs a C++ compiler)
    ray_address: str = ""
    # where members are flown: "auto" (CUDA when present), "cpu", "cuda:N"
    device: str = checked("auto", _flies_on, 'is not a device the simulator flies on ("auto", "cpu", "cuda", "cuda:1")')
    ga: GaConfig = field(default_factory=GaConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    worlds: WorldConfig = field(default_factory=WorldConfig)
    dvz: DvzParams = field(default_factory=DvzParams)
    gnn: GnnArch = field(default_factory=GnnArch)


_RUNTIME = ("generations", "threads", "workers", "chunk_members", "compile", "ray_address", "device")
_SECTIONS = {"ga": GaConfig, "sim": SimConfig, "worlds": WorldConfig, "dvz": DvzParams, "gnn": GnnArch}


def load_train_config(path: str | Path | None, **overrides: Any) -> TrainConfig:
    """The config from a TOML file (None: defaults) with top-level overrides (None values ignored)."""
    data = read_toml(path, TrainError, "training config") if path else {}
    where = str(path or "defaults")
    top = {k: v for k, v in data.items() if k not in _SECTIONS}
    sections = {k: dataclass_from_table(data.get(k, {}), cls, where, k, TrainError) for k, cls in _SECTIONS.items()}
    flat_fields = {f.name for f in fields(TrainConfig)} - set(_SECTIONS)
    base = TrainConfig()
    unknown = sorted(set(top) - flat_fields)
    if unknown:
        raise TrainError(f"{where}: unknown field(s) {unknown}; known: {sorted(flat_fields | set(_SECTIONS))}")
    for k, v in top.items():
        d = getattr(base, k)
        if type(v) is not type(d) and not (isinstance(d, float) and isinstance(v, int)):
            raise TrainError(f"{where}: {k}={v!r} must be a {type(d).__name__}")
    cfg = replace(base, **top, **sections)
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    return cfg.validate()


def _gen(seed: int, *salt: int) -> torch.Generator:
    h = seed
    for s in salt:
        h = (h * 1_000_003 + s) % (2 ** 62)
    return torch.Generator().manual_seed(h)


def _progress_text(rec: dict[str, Any]) -> str:
    return (f"best {rec['best']:.4g} mean {rec['mean']:.4g} arrived {100 * rec['arrived']:.0f}% "
            f"val {rec['val_fitness']:.4g} ({100 * rec['val_arrived']:.0f}% home)")


def _policy(cfg: TrainConfig) -> Policy:
    return Policy(cfg.gnn, cfg.dvz, load_airframe(cfg.airframe))


def _model(cfg: TrainConfig, genome: torch.Tensor, meta: dict[str, object]) -> GnnModel:
    return GnnModel(cfg.gnn, genome, asdict(cfg.dvz), cfg.sim.control_hz, cfg.airframe, meta)


def _write_text(text: str, path: Path) -> None:
    path.write_text(text)


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Write via a temporary file and rename, so a crash mid-write never leaves a torn file behind."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = False, evaluator: Evaluator | None = None,
          quiet: bool = False, overwrite: bool = False) -> list[dict[str, Any]]:
    """Run (or continue) training; returns the history. Writes checkpoint.pt, best.pt, history.json, fitness.png.

    A directory holding an earlier run's checkpoint is continued with `resume` or replaced with
    `overwrite`; anything else is refused, so a typo never wipes a long run.
    """
    out = Path(out_dir)
    ckpt_path = out / "checkpoint.pt"
    if not resume and not overwrite and ckpt_path.is_file():
        raise TrainError(f"{out} holds an earlier run's checkpoint: --resume to continue it, --overwrite to "
                         f"start again there, or another --out")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    policy = _policy(cfg)
    ev = evaluator or make_evaluator(cfg.ray_address, cfg.workers, cfg.device)
    try:
        return _run(cfg, out, ckpt_path, resume, ev, policy, quiet)
    finally:
        close = getattr(ev, "close", None)
        if evaluator is None and close is not None:
            close()                                   # worker processes end with the run


def _run(cfg: TrainConfig, out: Path, ckpt_path: Path, resume: bool, ev: Evaluator, policy: Policy,
         quiet: bool) -> list[dict[str, Any]]:
    # what decides the numbers must match to resume (not the length of the run, threads, chunking, compile or Ray)
    cfg_json = json.dumps({k: v for k, v in asdict(cfg).items() if k not in _RUNTIME}, sort_keys=True)
    history: list[dict[str, Any]] = []
    best_val = -math.inf
    start = 0
    if resume:
        if not ckpt_path.is_file():
            raise TrainError(f"--resume: no checkpoint at {ckpt_path}")
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if ck["config"] != cfg_json:
            raise TrainError(f"{ckpt_path} was written with a different config; resume with the same one")
        genomes, history, start, best_val = ck["genomes"], json.loads(ck["history"]), int(ck["next"]), ck["best_val"]
    else:
        genomes = init_genomes(cfg.gnn, cfg.ga.population, _gen(cfg.seed, 0))
    val_worlds = sample_worlds(N_VALIDATE_WORLDS, cfg.worlds, _gen(cfg.seed, 7, 7))
    gens = bar(cfg.generations, "train", "gen", quiet)
    gens.update(start)
    try:
        _generations(cfg, out, ckpt_path, ev, policy, genomes, history, start, best_val, val_worlds, cfg_json, gens)
    finally:
        gens.close()
    return history


def _generations(cfg: TrainConfig, out: Path, ckpt_path: Path, ev: Evaluator, policy: Policy, genomes: torch.Tensor,
                 history: list[dict[str, Any]], start: int, best_val: float, val_worlds: Any, cfg_json: str,
                 gens: Any) -> None:
    """Generations start.. of the run, appending to `history`; `gens` is the progress bar."""
    for g in range(start, cfg.generations):
        t0 = time.perf_counter()
        worlds = sample_worlds(cfg.worlds_per_generation, cfg.worlds, _gen(cfg.seed, 1, g))
        res = ev.evaluate(policy, genomes, worlds, cfg.sim, cfg.chunk_members, cfg.compile)
        top = torch.argsort(res.fitness, descending=True, stable=True)[:N_VALIDATE_MEMBERS]
        val = ev.evaluate(policy, genomes[top], val_worlds, cfg.sim, cfg.chunk_members, cfg.compile)
        vbest = int(torch.argmax(val.fitness))
        rec = {"generation": g, "best": float(res.fitness.max()), "mean": float(res.fitness.mean()),
               "median": float(res.fitness.median()), "arrived": float(res.arrived.float().mean()),
               "collided": float(res.collided.float().mean()),
               "best_arrived": float(res.arrived[top[0]].float().mean()),
               "val_fitness": float(val.fitness[vbest]), "val_arrived": float(val.arrived[vbest].float().mean()),
               "val_collided": float(val.collided[vbest].float().mean()),
               "member_steps": res.member_steps, "wall_s": time.perf_counter() - t0}
        if rec["val_fitness"] > best_val:
            best_val = rec["val_fitness"]
            model = _model(cfg, genomes[top[vbest]].clone(), {"generation": g, "val_fitness": best_val,
                                                              "val_arrived": rec["val_arrived"], "seed": cfg.seed,
                                                              "goal_tolerance_m": cfg.sim.goal_tolerance_m,
                                                              "device": _device_name(cfg),
                                                              "hardware": _hardware()})
            _atomic(out / "best.pt", model.save)
        history.append(rec)
        genomes = next_generation(genomes, res.fitness, cfg.ga, _gen(cfg.seed, 2, g)).genomes
        state = {"config": cfg_json, "genomes": genomes, "history": json.dumps(history), "next": g + 1,
                 "best_val": best_val}
        text = json.dumps(history, indent=1) + "\n"
        _atomic(ckpt_path, functools.partial(torch.save, state))
        _atomic(out / "history.json", functools.partial(_write_text, text))
        plot_history(history, out / "fitness.png")
        gens.set_postfix_str(_progress_text(rec), refresh=False)
        gens.update()


def _device_name(cfg: TrainConfig) -> str:
    if cfg.ray_address:
        return f"ray:{cfg.device}"
    try:
        dev = resolve_device(cfg.device)
    except RuntimeError:
        return cfg.device
    return torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"


def _hardware() -> str:
    return f"{os.cpu_count()} CPU cores ({platform.processor() or platform.machine()}), torch {torch.__version__}"


def plot_history(history: list[dict[str, Any]], path: Path) -> None:
    """Best, mean and validation fitness per generation (symlog) and the share of members home."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gens = [h["generation"] for h in history]
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a.plot(gens, [h["best"] for h in history], label="best")
    a.plot(gens, [h["mean"] for h in history], label="mean")
    a.plot(gens, [h["val_fitness"] for h in history], label="validation (best of top 10)")
    a.set_yscale("symlog")
    a.set_ylabel("fitness  -(int t e^2 dt + sum I)")
    a.legend()
    b.plot(gens, [h["arrived"] for h in history], label="population")
    b.plot(gens, [h["val_arrived"] for h in history], label="validation")
    b.set_ylabel("share of episodes at the goal")
    b.set_xlabel("generation")
    b.set_ylim(0, 1)
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
