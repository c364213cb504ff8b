"""SITL end to end: hil_bridge (lockstep) and the service as separate processes over UDP loopback,
flying from the bridge's own simulated rangefinders; metrics from the bridge's ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.cli import main
from companion.eval.sitl import fly_sitl
from companion.service.flightlog import replay

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


@pytest.mark.parametrize("scenario", ["single-static", "line-of-obstacles", "moving-head-on"])
def test_service_flies_apf_cc_in_sitl(scenario: str, tmp_path: Path) -> None:
    r = fly_sitl(scenario, "apf-cc", workdir=tmp_path)        # the default: no preset, no parameters
    m = r.metrics
    assert m.reached_goal and not m.collided, (m, r.failsafes)
    # cruise, not the thesis's 0.2 m carrot (which PX4's position loop, MPC_XY_P 0.95, flies at 0.19 m/s)
    assert m.path_time_s is not None and m.path_length_m / m.path_time_s > 0.5
    assert m.closest_approach_m is not None and m.closest_approach_m > 0.2     # the vehicle's radius
    assert m.rotor_curvature is not None and len(m.rotor_curvature) == 4
    assert r.engaged_at_s is not None and r.failsafes == {}
    # the service saw the obstacle through the bridge's scanner, not from ground truth
    log = [rec for line in (tmp_path / "flight.jsonl").read_text().splitlines()
           if "obstacles" in (rec := json.loads(line))]                # planned ticks (holds are logged too)
    assert max(len(rec["obstacles"]["pos_m"]) for rec in log) >= 1
    n, bad = replay(tmp_path / "flight.jsonl")                                # replay reproduces every setpoint
    assert n > 100 and bad == 0


def test_service_flies_apf_cc_3d_over_the_line_from_the_3d_scanner(tmp_path: Path) -> None:
    """3-D sensing end to end: the bridge's levelled 3-D scanner as a range image on Zenoh, clustered into
    objects with heights, so the planner sees a wall it can pass over (design.md section 6)."""
    r = fly_sitl("over-line-3d", "apf-cc-3d", workdir=tmp_path)
    m = r.metrics
    assert m.reached_goal and not m.collided, (m, r.failsafes)
    assert m.closest_approach_m is not None and m.closest_approach_m > 0.2
    log = [rec for line in (tmp_path / "flight.jsonl").read_text().splitlines()
           if "obstacles" in (rec := json.loads(line))]                # planned ticks (holds are logged too)
    over = [rec for rec in log if 2.2 < rec["state"]["pos_m"][1] < 2.8]
    assert over and min(rec["state"]["pos_m"][2] for rec in over) > 0.7 + 0.2   # over the 0.7 m wall, clear
    heights = [h for rec in log for h in rec["obstacles"]["half_height_m"]]
    assert heights and min(heights) < 0.5             # obstacles with sensed heights, not assumed tall poles
    n, bad = replay(tmp_path / "flight.jsonl")
    assert n > 100 and bad == 0


def test_evaluate_sitl_cli_writes_json_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["evaluate", "--sim", "sitl", "--planner", "apf-cc", "--scenario", "single-static",
                 "--json", str(out), "--plot", str(png)]) == 0
    data = json.loads(out.read_text())
    assert data["sim"] == "sitl" and data["reached_goal"] and not data["collided"]
    assert len(data["rotor_curvature"]) == 4 and data["trajectory"][0][0] == 0.0
    assert png.stat().st_size > 20_000
    assert "(sitl): reached goal" in capsys.readouterr().out


def test_sitl_pairs_flown_at_once_do_not_interfere(tmp_path: Path) -> None:
    """Three bridge + service pairs at once (each on its own free ports, as `compare --sim sitl --jobs N`
    flies them): lockstep makes a flight a function of its inputs, so each must equal the same flight
    flown alone, to the ground-truth sample."""
    from concurrent.futures import ThreadPoolExecutor

    alone = fly_sitl("line-of-obstacles", "apf-cc", workdir=tmp_path / "alone")
    with ThreadPoolExecutor(3) as pool:
        together = list(pool.map(lambda k: fly_sitl("line-of-obstacles", "apf-cc", workdir=tmp_path / f"pair{k}"),
                                 range(3)))
    for r in together:
        assert r.metrics.reached_goal and not r.metrics.collided
        assert r.pos_m.shape == alone.pos_m.shape and (r.pos_m == alone.pos_m).all()


def test_the_depth_camera_alone_flies_single_static(tmp_path: Path) -> None:
    """`--sensors depth`: the bridge flies its forward camera and no scanner; the service hears only its ROS 2
    frames on Zenoh and flies the 3-D planner on them."""
    r = fly_sitl("single-static", "apf-cc-3d", workdir=tmp_path, sensors="depth")
    m = r.metrics
    assert m.reached_goal and not m.collided, (m, r.failsafes)
    assert m.closest_approach_m is not None and m.closest_approach_m > 0.2
    said = [ln for ln in (tmp_path / "service.log").read_text().splitlines() if "range input folded in" in ln]
    assert len(said) == 1
    folded = json.loads(said[0].split("folded in: ", 1)[1].split("; dropped", 1)[0].replace("'", '"'))
    assert folded.get("depth_image", 0) > 100                         # the camera's frames, folded
    assert "OBSTACLE_DISTANCE" not in folded and "OBSTACLE_DISTANCE_3D" not in folded     # no scanner
