"""The shipped GNN model (models/gnn-72x36.pt) against issue 5's targets, in the fast harness and SITL."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.eval.harness import fly
from companion.eval.sitl import fly_sitl
from companion.planning.gnn import load_model
from companion.planning.gnn_planner import DEFAULT_MODEL, GnnPlanner
from companion.world.scenario import load_scenario

RANDOM_SEEDS = 20      # the model card reports all 50 of issue 5's seeds; CI flies the first 20


def test_shipped_model_is_the_default_grid() -> None:
    m = load_model(DEFAULT_MODEL, (72, 36))
    assert m.arch.n_params == m.genome.numel() and Path(DEFAULT_MODEL).with_suffix(".md").is_file()


@pytest.mark.parametrize("scenario", ["single-static", "head-on", "moving-head-on"])
def test_shipped_model_flies_the_seed_scenarios(scenario: str) -> None:
    res = fly(load_scenario(scenario), GnnPlanner.from_file())
    assert res.metrics.reached_goal and not res.metrics.collided, res.metrics


@pytest.mark.slow
def test_shipped_model_in_random_dense_worlds() -> None:
    ok = 0
    for seed in range(RANDOM_SEEDS):
        m = fly(load_scenario("random-dense", seed), GnnPlanner.from_file()).metrics
        ok += m.reached_goal and not m.collided
    assert ok >= 0.8 * RANDOM_SEEDS, f"{ok}/{RANDOM_SEEDS} random-dense seeds reached the goal"


@pytest.mark.slow
def test_shipped_model_flies_single_static_in_sitl(tmp_path: Path) -> None:
    r = fly_sitl("single-static", "gnn", workdir=tmp_path)
    assert r.metrics.reached_goal and not r.metrics.collided, (r.metrics, r.failsafes)
