"""`companion train`: seeded and deterministic, resumable to the bit, outputs a loadable model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from companion.cli import main
from companion.learning.train import TrainError, load_train_config, train
from companion.planning.gnn import load_model

TINY = """
seed = 5
generations = 2
worlds_per_generation = 1
[ga]
population = 20
parents = 4
children_per_pair = 10
mutation_prob = 0.05
[sim]
episode_s = 1.0
[worlds]
n_obstacles = 3
"""


def _cfg(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.mark.slow
def test_same_seed_same_history_and_resume_matches(tmp_path: Path) -> None:
    cfg = load_train_config(_cfg(tmp_path))
    a = train(cfg, tmp_path / "a", quiet=True)
    b = train(cfg, tmp_path / "b", quiet=True)
    strip = [{k: v for k, v in h.items() if k != "wall_s"} for h in a]
    assert strip == [{k: v for k, v in h.items() if k != "wall_s"} for h in b]
    # one generation, then resume for the second: same history and population as the straight run
    from dataclasses import replace
    train(replace(cfg, generations=1), tmp_path / "c", quiet=True)
    c = train(cfg, tmp_path / "c", resume=True, quiet=True)
    assert strip == [{k: v for k, v in h.items() if k != "wall_s"} for h in c]
    ga = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["genomes"]
    gc = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=True)["genomes"]
    assert torch.equal(ga, gc)
    for name in ("best.pt", "history.json", "fitness.png", "checkpoint.pt"):
        assert (tmp_path / "a" / name).is_file()
    model = load_model(tmp_path / "a" / "best.pt", (72, 36))
    assert model.genome.shape == (model.arch.n_params,)
    assert json.loads((tmp_path / "a" / "history.json").read_text())[1]["generation"] == 1


def test_cli_train_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _cfg(tmp_path)
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "o"), "--generations", "1", "--quiet"]) == 0
    assert "1 generations" in capsys.readouterr().out
    assert not list((tmp_path / "o").glob("*.tmp"))             # written via a temporary file and a rename
    again = ["train", "--config", str(cfg), "--out", str(tmp_path / "o"), "--generations", "1", "--quiet"]
    assert main(again) == 2                                       # an earlier run is never silently replaced
    assert "earlier run's checkpoint" in capsys.readouterr().err
    assert main([*again, "--overwrite"]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[ga]\npopulation = 7\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "population" in capsys.readouterr().err
    with pytest.raises(TrainError, match="unknown field"):
        _bad(tmp_path)
    with pytest.raises(TrainError, match="no checkpoint"):
        train(load_train_config(cfg), tmp_path / "empty", resume=True, quiet=True)
    with pytest.raises(TrainError, match="device='gpu0' is not a device"):
        load_train_config(cfg, device="gpu0")
    with pytest.raises(TrainError, match="device='meta' is not a device"):
        load_train_config(cfg, device="meta")
    with pytest.raises(TrainError, match="threads=100000"):
        load_train_config(cfg, threads=100000)
    for table, why in (("[worlds]\nclear_m = nan\n", "worlds.clear_m"),
                       ("[worlds]\nmax_alt_m = 1e9\n", "worlds.max_alt_m"),
                       ("[sim]\ngoal_tolerance_m = inf\n", "sim.goal_tolerance_m"),
                       ("[gnn]\nn_theta = 2\npool_theta = 2\n", "gnn.n_theta")):
        odd = tmp_path / "odd.toml"
        odd.write_text(table)
        with pytest.raises(TrainError, match=why):
            load_train_config(odd)
    if not torch.cuda.is_available():      # a CUDA device asked of a machine without one: the CLI names it
        assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "c"), "--device", "cuda", "--quiet"]) == 2
        assert "device='cuda'" in capsys.readouterr().err


def _bad(tmp_path: Path) -> None:
    p = tmp_path / "typo.toml"
    p.write_text("generatons = 3\n")
    load_train_config(p)


def test_ray_address_without_ray_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from companion.learning.evaluators import RayEvaluator

    monkeypatch.setitem(sys.modules, "ray", None)               # as on an install without the [ray] extra
    with pytest.raises(RuntimeError, match=r"needs Ray.*companion-avoid\[ray\]"):
        RayEvaluator("127.0.0.1:6379")


def _strip(history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in h.items() if k != "wall_s"} for h in history]


@pytest.mark.slow
def test_train_on_a_real_local_ray_cluster_matches_local(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A one-node Ray cluster on loopback, started and stopped here; `companion train --ray-address` in
    another process connects to it, its chunks run as Ray tasks, and the history equals a local run's."""
    import shutil
    import subprocess
    import sys
    import tempfile

    ray_exe = Path(sys.executable).with_name("ray")
    monkeypatch.setenv("HOME", str(tmp_path))                    # the auth token goes to ~/.ray/auth_token
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")   # one node: every address is 127.0.0.1
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    gen = subprocess.run([str(ray_exe), "get-auth-token", "--generate"], capture_output=True, text=True,
                         timeout=120)                            # the README's step before `ray start`
    assert gen.returncode == 0, gen.stderr[-2000:]
    assert (tmp_path / ".ray" / "auth_token").stat().st_size > 0
    # imported after the settings above: Ray reads them once
    import ray

    cfg = _cfg(tmp_path)
    session = tempfile.mkdtemp(prefix="ray-", dir="/tmp")       # short: Ray's unix sockets live under it
    ctx = ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=200 * 1024 ** 2,
                   _temp_dir=session, configure_logging=False, log_to_driver=False)
    try:
        addr = ctx.address_info["gcs_address"]
        assert addr.startswith("127.0.0.1:")
        r = subprocess.run([sys.executable, "-m", "companion", "train", "--config", str(cfg), "--out",
                            str(tmp_path / "ray"), "--ray-address", addr, "--quiet"],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "2 generations" in r.stdout
    finally:
        ray.shutdown()
        shutil.rmtree(session, ignore_errors=True)
    assert load_model(tmp_path / "ray" / "best.pt", (72, 36)).meta["device"] == "ray:auto"
    remote = json.loads((tmp_path / "ray" / "history.json").read_text())
    local = train(load_train_config(cfg), tmp_path / "local", quiet=True)
    assert len(remote) == 2 and _strip(remote) == _strip(local)


@pytest.mark.slow
def test_worker_processes_give_the_same_result_as_in_process(tmp_path: Path) -> None:
    from companion.learning.evaluators import LocalEvaluator, PoolEvaluator
    from companion.learning.train import _gen, _policy
    from companion.planning.gnn import init_genomes
    from companion.world.batch import sample_worlds

    cfg = load_train_config(_cfg(tmp_path))
    worlds = sample_worlds(1, cfg.worlds, _gen(0, 1))
    genomes = init_genomes(cfg.gnn, 12, _gen(0, 2))
    pool = PoolEvaluator(2)
    try:
        a = pool.evaluate(_policy(cfg), genomes, worlds, cfg.sim, 6, False)
    finally:
        pool.close()
    b = LocalEvaluator().evaluate(_policy(cfg), genomes, worlds, cfg.sim, 6, False)
    # workers run one torch thread each: equal to float rounding (to the bit at equal thread counts)
    assert torch.allclose(a.fitness, b.fitness, rtol=1e-6) and a.member_steps == b.member_steps
    assert torch.equal(a.arrived, b.arrived) and torch.equal(a.collided, b.collided)
