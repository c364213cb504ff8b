"""`companion compare`: a tiny run end to end (files and keys), the aggregation and the computed claims."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main
from companion.eval.compare import CompareConfig, CompareError, aggregate, density_file, fly_job, plan_jobs
from companion.eval.compare_report import CLAIMS, markdown
from companion.world.scenario import load_scenario

CELL_KEYS = {"planner", "scenario", "n", "success_rate", "collision_rate", "mean_time_s", "mean_speed_mps",
             "closest_approach_m", "path_ratio", "mean_curvature", "compute_us_p99"}


def test_compare_writes_markdown_json_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "docs" / "comparison.md"
    code = main(["compare", "--planners", "apf-cc", "bendyruler:indoor", "--scenarios", "head-on", "random-dense",
                 "--seeds", "1", "--densities", "0.5", "1", "--jobs", "2", "--max-time", "40", "--quiet",
                 "--out", str(out)])
    assert code == 0
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["config"]["planners"] == ["apf-cc", "bendyruler:indoor"]
    assert data["flights_flown"] == 2 * (2 + 1)           # two scenarios and the 0.5x density, per planner
    cells = {(c["planner"], c["scenario"]): c for c in data["cells"]}
    assert set(cells) == {(p, s) for p in ("apf-cc", "bendyruler:indoor") for s in ("head-on", "random-dense")}
    for c in cells.values():
        assert set(c) == CELL_KEYS and c["n"] == 1 and 0.0 <= c["success_rate"] <= 1.0
    assert cells[("apf-cc", "head-on")]["success_rate"] == 1.0        # both fly head-on in the harness
    assert cells[("bendyruler:indoor", "head-on")]["success_rate"] == 1.0
    assert cells[("apf-cc", "head-on")]["mean_speed_mps"] > 0
    assert {(d["planner"], d["density"]) for d in data["density"]} == {
        (p, d) for p in ("apf-cc", "bendyruler:indoor") for d in (0.5, 1.0)}
    assert data["params"]["bendyruler:indoor"]["OA_MARGIN_MAX"] == 0.4
    text = out.read_text()
    assert "| head-on |" in text and "bendyruler:indoor" in text and "## Where the thesis's claims hold" in text
    assert "- apf-cc: 0 of 3 flights collided" in text
    for name in ("comparison-head-on.png", "comparison-random-dense.png", "comparison-density.png"):
        assert (out.parent / name).stat().st_size > 1000
        assert name in text


def test_compare_refuses_unknown_names_and_counts() -> None:
    with pytest.raises(CompareError, match="unknown planner 'rrt'"):
        CompareConfig(planners=("rrt",)).validate()
    with pytest.raises(CompareError, match="unknown preset 'fast'"):
        CompareConfig(planners=("px4-cp:fast",)).validate()
    with pytest.raises(CompareError, match="unknown scenario 'maze'"):
        CompareConfig(scenarios=("maze",)).validate()
    with pytest.raises(CompareError, match="--seeds=0"):
        CompareConfig(seeds=0).validate()
    assert main(["compare", "--planners", "nope", "--quiet"]) == 2


def test_jobs_fly_fixed_scenarios_once_and_generated_ones_per_seed(tmp_path: Path) -> None:
    cfg = CompareConfig(seeds=3, planners=("apf",), scenarios=("head-on", "forest-fast", "random-dense"),
                        densities=(1.0, 2.0))
    jobs = plan_jobs(cfg, tmp_path)
    labels = [j.label for j in jobs]
    assert labels.count("head-on") == 1 and labels.count("forest-fast") == 3 and labels.count("random-dense") == 3
    assert labels.count("random-dense-x2") == 3 and "random-dense-x1" not in labels   # 1x reuses random-dense
    assert [j.keep_trajectory for j in jobs if j.label == "forest-fast"] == [True, False, False]


def test_the_airframe_and_cruise_speed_reach_every_kinematic_flight(tmp_path: Path) -> None:
    cfg = CompareConfig(seeds=1, planners=("apf-cc",), scenarios=("head-on",), densities=(),
                        airframe="ardrone2-outdoor", cruise_speed_mps=3.0)
    (job,) = plan_jobs(cfg, tmp_path)
    assert (job.airframe, job.cruise_speed_mps) == ("ardrone2-outdoor", 3.0)
    fast, slow = fly_job(job), fly_job(replace(job, cruise_speed_mps=1.0))
    assert fast["success"] and slow["success"] and fast["time_s"] < slow["time_s"]
    with pytest.raises(CompareError, match=r"--airframe.*unknown airframe 'glider'"):
        CompareConfig(airframe="glider").validate()
    with pytest.raises(CompareError, match=r"--cruise-speed.*needs --sim kinematic"):
        CompareConfig(sim="sitl", cruise_speed_mps=3.0).validate()
    with pytest.raises(CompareError, match=r"--airframe.*needs --sim kinematic"):
        CompareConfig(sim="sitl", airframe="ardrone2-outdoor").validate()


def test_density_files_scale_the_obstacle_counts(tmp_path: Path) -> None:
    base = load_scenario("random-dense", 4)
    double = load_scenario(str(density_file(2.0, tmp_path)), 4)
    assert len(double.obstacles) == 2 * len(base.obstacles)
    assert double.goal_m == base.goal_m and double.name == "random-dense-x2"


def _flight(planner: str, ok: bool, t: float | None, collided: bool = False) -> dict[str, Any]:
    return {"planner": planner, "scenario": "s", "success": ok, "collided": collided, "time_s": t,
            "mean_speed_mps": 5.0 / t if t else None, "closest_approach_m": 0.3 if ok else 0.1,
            "path_length_m": 5.5, "straight_m": 5.0, "mean_curvature": 1e-6, "compute_us_p99": 100.0}


def test_aggregate_counts_success_and_averages_successful_flights() -> None:
    (cell,) = aggregate([_flight("a", True, 10.0), _flight("a", True, 20.0), _flight("a", False, None, True)],
                        "scenario")
    assert cell["n"] == 3 and cell["success_rate"] == pytest.approx(2 / 3)
    assert cell["collision_rate"] == pytest.approx(1 / 3)
    assert cell["mean_time_s"] == 15.0 and cell["closest_approach_m"] == 0.1
    assert cell["path_ratio"] == pytest.approx(1.1) and cell["mean_speed_mps"] == pytest.approx(0.375)


def _cell(planner: str, scenario: str, success: float, t: float | None = None, curv: float = 1e-6,
          ratio: float = 1.1) -> dict[str, Any]:
    return {"planner": planner, "scenario": scenario, "n": 1, "success_rate": success, "collision_rate": 0.0,
            "mean_time_s": t, "mean_speed_mps": None, "closest_approach_m": 0.3, "path_ratio": ratio,
            "mean_curvature": curv, "compute_us_p99": 50.0}


@pytest.mark.parametrize(("cc_time", "cc_success", "want"), [(10.0, 1.0, "holds"), (30.0, 1.0, "does not hold"),
                                                            (None, 0.0, "does not hold")])
def test_claims_are_judged_from_the_numbers(cc_time: float | None, cc_success: float, want: str) -> None:
    cells = [_cell("apf", "line-of-obstacles", 1.0, 20.0, 2e-6), _cell("apf-cc", "line-of-obstacles", cc_success,
                                                                      cc_time, 1e-6)]
    result = {"cells": cells, "density": [], "params": {}, "flights_flown": 2, "wall_s": 1.0, "flights": [],
              "config": {"planners": ["apf", "apf-cc"], "scenarios": ["line-of-obstacles"], "sim": "kinematic",
                         "seeds": 1, "jobs": 1}}
    text = markdown(result, "companion compare", [])
    claim = CLAIMS[1][0]
    line = next(ln for ln in text.splitlines() if claim in ln)
    assert line.startswith(f"- **{want}**")
    assert "not tested" in next(ln for ln in text.splitlines() if CLAIMS[6][0] in ln)
