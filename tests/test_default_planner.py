"""The default planner is the one for the range data the vehicle has: apf-cc on planar data, apf-cc-3d once
3-D data is heard (the service) or in a 3-D scenario (evaluate, fleet); the same default everywhere."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from companion.config import PlannerConfig, ServiceConfig
from companion.core.compat import tomllib
from companion.eval.evaluate import evaluate
from companion.planning import AUTO, BY_DATA, MultipointAPF, ParamError, resolve_planner
from companion.service.pilot import Pilot
from companion.service.recorder import Recorder

POINTS = (np.zeros((1, 3)), 0.0)


def test_auto_is_the_default_and_resolves_by_the_data() -> None:
    assert PlannerConfig().name == AUTO
    assert resolve_planner(AUTO, 2) == "apf-cc" and resolve_planner(AUTO, 3) == "apf-cc-3d"
    assert resolve_planner("apf", 3) == "apf"                 # a named planner is flown as named
    with pytest.raises(ParamError):
        resolve_planner(AUTO, 4)


def test_a_preset_goes_with_whichever_planner_auto_picks(caplog: pytest.LogCaptureFixture) -> None:
    cfg = ServiceConfig(planner=PlannerConfig(preset="sensed-apf-cc", params=(("C", 12.0),)))
    pilot = Pilot(cfg.validate())
    planar = pilot.planner
    pilot.three_d_heard(SimpleNamespace(points={"3d": POINTS}))                          # type: ignore[arg-type]
    for planner, dims in ((planar, 2), (pilot.planner, 3)):
        assert planner.spec.dims == dims                                                  # type: ignore[attr-defined]
        assert planner.params.A == 5.0 and planner.params.C == 12.0                      # type: ignore[attr-defined]


def test_the_service_switches_to_3d_once_3d_data_is_heard(caplog: pytest.LogCaptureFixture) -> None:
    cfg = ServiceConfig()
    pilot = Pilot(cfg)
    recorder = Recorder(cfg, pilot.spec)
    assert pilot.name == "apf-cc" and isinstance(pilot.planner, MultipointAPF) and pilot.planner.spec.dims == 2
    with caplog.at_level(logging.INFO, logger="companion"):
        pilot.three_d_heard(SimpleNamespace(points={"scan": POINTS, "sector": POINTS}))   # type: ignore[arg-type]
        assert pilot.name == "apf-cc"                         # planar data: stays planar
        pilot.three_d_heard(SimpleNamespace(points={"scan": POINTS, "3d": POINTS}))       # type: ignore[arg-type]
        assert pilot.name == "apf-cc-3d" and pilot.guidance.planner is pilot.planner
        assert pilot.planner.spec.dims == 3                   # type: ignore[attr-defined]
        assert recorder.planner_spec["name"] == "apf-cc-3d"   # every later tick record says so (replay follows)
        pilot.three_d_heard(SimpleNamespace(points={"range_image": POINTS}))              # type: ignore[arg-type]
    said = [r.getMessage() for r in caplog.records]
    assert said == ["3-D range data heard (OBSTACLE_DISTANCE_3D): planner apf-cc-3d"]


def test_a_named_planner_never_switches() -> None:
    pilot = Pilot(ServiceConfig(planner=PlannerConfig(name="apf-cc")))
    pilot.three_d_heard(SimpleNamespace(points={"range_image": POINTS}))                  # type: ignore[arg-type]
    assert pilot.name == "apf-cc" and pilot.planner.spec.dims == 2                        # type: ignore[attr-defined]


def test_evaluate_flies_the_default_for_the_scenario() -> None:
    assert evaluate(AUTO, "single-static").planner == BY_DATA[2]
    assert evaluate(AUTO, "over-line-3d").planner == BY_DATA[3]


def test_the_shipped_config_flies_the_default(tmp_path) -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "deploy" / "companion.toml").read_text()
    assert tomllib.loads(text)["planner"]["name"] == PlannerConfig().name


def test_a_depth_cameras_frames_switch_auto_to_3d(caplog: pytest.LogCaptureFixture) -> None:
    pilot = Pilot(ServiceConfig())
    with caplog.at_level(logging.INFO, logger="companion"):
        pilot.three_d_heard(SimpleNamespace(points={"depth_image": POINTS}))              # type: ignore[arg-type]
    assert pilot.name == "apf-cc-3d" and pilot.planner.spec.dims == 3                     # type: ignore[attr-defined]
    assert [r.getMessage() for r in caplog.records] == ["3-D range data heard (a depth camera): planner apf-cc-3d"]
