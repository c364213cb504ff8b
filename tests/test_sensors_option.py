"""`--sensors`: what a SITL vehicle carries. The kinematic harness has no sensors and refuses any but the scan;
the choice is checked and recorded."""

from __future__ import annotations

import pytest

from companion.cli import main
from companion.eval.compare import CompareConfig, CompareError, plan_jobs
from companion.eval.evaluate import evaluate


def test_the_kinematic_harness_refuses_a_depth_camera() -> None:
    with pytest.raises(ValueError, match="needs --sim sitl"):
        evaluate("apf-cc", "single-static", sim="kinematic", sensors="depth")
    with pytest.raises(CompareError, match="needs --sim sitl"):
        CompareConfig(sensors="depth+scan").validate()
    with pytest.raises(CompareError, match="must be one of scan, depth, depth"):
        CompareConfig(sim="sitl", sensors="lidar").validate()
    assert main(["evaluate", "--scenario", "single-static", "--sensors", "depth", "--quiet"]) != 0


def test_the_scan_is_the_default_and_recorded() -> None:
    ev = evaluate("auto", "single-static")
    out = ev.as_json(with_trajectory=False)
    assert out["sensors"] == "scan" and out["planner"] == "apf-cc"


def test_compare_passes_the_sensors_to_every_flight(tmp_path: object) -> None:
    cfg = CompareConfig(sim="sitl", sensors="depth", seeds=2, planners=("apf-cc-3d",),
                        scenarios=("single-static", "random-dense"), densities=()).validate()
    jobs = plan_jobs(cfg, tmp_path)  # type: ignore[arg-type]
    assert len(jobs) == 3 and {j.sensors for j in jobs} == {"depth"}
