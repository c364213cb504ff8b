"""The command-line contracts of design.md section 9, run as a user would."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import main

KEYS = {"planner", "scenario", "sim", "seed", "params", "reached_goal", "collided", "path_time_s",
        "lifetime_s", "closest_approach_m", "mean_curvature", "path_length_m", "compute_us_mean",
        "compute_us_p99", "rotor_curvature", "trajectory"}


def test_evaluate_writes_json_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    code = main(["evaluate", "--planner", "apf-cc-3d", "--scenario", "over-line-3d", "--preset",
                 "thesis-apf-cc-3d", "--json", str(out), "--plot", str(png)])
    assert code == 0
    data = json.loads(out.read_text())
    assert set(data) >= KEYS
    assert data["reached_goal"] and data["rotor_curvature"] is None and data["sim"] == "kinematic"
    assert data["params"]["A"] == 100.0 and data["params"]["C"] == 10.0
    t0, x0, y0, z0 = data["trajectory"][0]
    assert (t0, x0, y0, z0) == (0.0, 0.0, 0.0, 1.0)
    assert data["trajectory"][1][0] == pytest.approx(1 / 240)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    said = capsys.readouterr().out
    assert "reached goal" in said and f"JSON written to {out}" in said and f"plot written to {png}" in said


def test_evaluate_without_json_prints_a_short_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--planner", "apf", "--scenario", "single-static"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and len(out) < 400 and "trajectory" not in out
    assert out.startswith("apf on single-static (kinematic): reached goal, time ")


def test_evaluate_prints_json_to_stdout_and_takes_params(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--planner", "apf", "--scenario", "single-static", "--param", "k=10",
                 "eta=0.1", "--seed", "3", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)                                        # stdout is exactly the one JSON object
    assert data["params"]["A"] == 100.0 and data["params"]["k"] == pytest.approx(10.0)
    assert "reached goal" in err and "reached goal" not in out


def test_random_dense_seed_is_reported(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--planner", "apf-cc-3d", "--scenario", "random-dense", "--seed", "5",
                 "--max-time", "5", "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["seed"] == 5


def test_sweep_prints_both_tables(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--sweep", "k=1,10", "eta=0.1,1", "--max-time", "40"]) == 0
    out = capsys.readouterr().out
    assert "Time to completion (s)" in out and "Distance of closest approach (m)" in out
    assert "bit-identical trajectories: yes" in out


@pytest.mark.parametrize("argv,msg", [
    (["evaluate", "--scenario", "nowhere"], "unknown scenario"),
    (["evaluate", "--scenario", "single-static", "--param", "eta=-1"], "eta"),
    (["evaluate", "--scenario", "nowhere", "--sim", "sitl"], "unknown scenario"),
    (["evaluate", "--sweep", "k=1", "A=2"], "k=... and eta="),
])
def test_bad_input_is_a_clear_error(argv: list[str], msg: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


def test_bad_param_name_is_rejected_by_the_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["evaluate", "--scenario", "single-static", "--param", "gain=3"])
    assert "unknown parameter 'gain'" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_planner_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "planner", "--ticks", "30", "--flights", "3", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for name in ("apf", "apf-arc", "apf-cc", "apf-cc-3d"):
        for n in ("10", "100", "1000"):
            t = data["planner_us"][name][n]
            assert 0 < t["p50_us"] <= t["p99_us"]
        h = data["harness"][name]
        assert h["real_time_factor"] > 1.0 and h["reached_goal"]
        assert h["flights"] == 3 and sorted(h["real_time_factors"])[1] == h["real_time_factor"]


def test_console_script_and_example_run_headless(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("companion")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "companion"]
    r = subprocess.run([*cmd, "--help"], capture_output=True, text=True, check=True)
    assert "evaluate" in r.stdout and "bench" in r.stdout
    png = tmp_path / "ex.png"
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "examples" / "fly_scenario.py"), "--out", str(png)],
                       capture_output=True, text=True, check=True, env={**os.environ, "MPLBACKEND": "Agg"},
                       cwd=root)
    assert "reached=True" in r.stdout and png.exists()


@pytest.mark.slow
def test_gnn_example_trains_and_flies_headless(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "examples" / "train_tiny_gnn.py"), "--out", str(tmp_path / "g")],
                       capture_output=True, text=True, check=True, env={**os.environ, "MPLBACKEND": "Agg"},
                       cwd=root, timeout=300)
    assert "2 generations" in r.stdout and "flew single-static" in r.stdout
    assert (tmp_path / "g" / "best.pt").is_file() and (tmp_path / "g" / "fitness.png").is_file()


def test_sweep_json_to_stdout_is_the_json_alone(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--sweep", "k=1", "eta=0.1,1", "--max-time", "20", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)
    assert len(data["cells"]) == 2 and "Time to completion (s)" in err


def test_a_named_subcommand_builds_its_parser_alone_and_the_same() -> None:
    """`companion run` builds only the run parser (the service starts without the evaluation modules), with the
    very options the full command line gives it; a word that is no subcommand still gets the full parser."""
    from companion.cli import SUBCOMMANDS, build_parser

    def options(ap: argparse.ArgumentParser, name: str) -> list[tuple[str, ...]]:
        sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
        return [tuple(a.option_strings) for a in sub.choices[name]._actions]

    for name in SUBCOMMANDS:
        alone = build_parser(name)
        sub = next(a for a in alone._actions if isinstance(a, argparse._SubParsersAction))
        assert list(sub.choices) == [name]
        assert options(alone, name) == options(build_parser(), name)
    code = ("import sys; from companion.cli import build_parser; build_parser('run'); "
            "print(sorted(m for m in ('companion.eval.compare', 'companion.eval.fleet', 'companion.eval.tune') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    with pytest.raises(SystemExit):
        main(["no-such-command"])
