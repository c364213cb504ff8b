"""The reduced quadrotor and its autopilot respect the AR.Drone firmware limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.vehicle.airframe import AirframeError, load_airframe, parse_airframe
from companion.vehicle.model import AttitudeCommand, PositionController, QuadModel

DT = 1 / 240


@pytest.mark.parametrize("name", ["ardrone2-indoor", "ardrone2-outdoor"])
def test_airframes_load_with_firmware_defaults(name: str) -> None:
    af = load_airframe(name)
    assert 1.4 < af.thrust_to_weight < 1.8
    assert math.radians(12) - 1e-3 <= af.max_tilt_rad <= math.radians(20) + 1e-3
    assert 0.7 <= af.max_vz_mps <= 1.0


def test_hover_holds_position() -> None:
    af = load_airframe()
    m = QuadModel(af, np.array([0.0, 0.0, 1.0]))
    ctrl = PositionController(af)
    for _ in range(240 * 5):
        m.step(ctrl.command(m, np.array([0.0, 0.0, 1.0]), None, DT), DT)
    assert np.allclose(m.pos, (0.0, 0.0, 1.0), atol=1e-6)


def test_step_command_respects_tilt_and_vertical_speed_limits() -> None:
    af = load_airframe()
    m = QuadModel(af, np.array([0.0, 0.0, 1.0]))
    ctrl = PositionController(af)
    max_tilt = max_vz = 0.0
    for _ in range(240 * 6):
        m.step(ctrl.command(m, np.array([20.0, -20.0, 8.0]), None, DT), DT)
        max_tilt = max(max_tilt, abs(m.roll), abs(m.pitch))
        max_vz = max(max_vz, m.vel[2])
    assert max_tilt <= af.max_tilt_rad + 1e-12
    assert max_tilt > 0.9 * af.max_tilt_rad          # the limit is reached, not merely respected
    assert max_vz <= af.max_vz_mps * 1.02             # within the loop's small overshoot
    assert max_vz > 0.95 * af.max_vz_mps


def test_yaw_rate_is_limited() -> None:
    af = load_airframe()
    m = QuadModel(af, np.array([0.0, 0.0, 1.0]))
    m.step(AttitudeCommand(0.0, 0.0, 0.0, 50.0), DT)
    assert m.yaw == pytest.approx(af.max_yaw_rate_rad_s * DT)


def test_airframe_file_errors_name_the_field() -> None:
    data = {"name": "x"}
    with pytest.raises(AirframeError, match="missing fields"):
        parse_airframe(data, "x.toml")
    with pytest.raises(AirframeError, match="unknown airframe"):
        load_airframe("concorde")
