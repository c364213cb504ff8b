"""The velocity estimate's bias against its own position (guidance/bias.py), and guidance flying with it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.guidance.bias import JUMP_MPS, VelocityBias
from companion.guidance.guidance import Command, Guidance, GuidanceConfig
from companion.planning import make_planner
from companion.planning.cruise import CruiseConfig
from companion.vehicle.airframe import load_airframe
from companion.vehicle.estimator import Estimator, EstimatorConfig

DT = 0.02


def _fly_estimate(vb: VelocityBias, true_vel: tuple[float, float], bias: tuple[float, float], seconds: float,
                  t0: float = 0.0, p0: tuple[float, float] = (0.0, 0.0)) -> tuple[float, tuple[float, float]]:
    """Feed vb an estimate whose position moves at true_vel and whose velocity reads true_vel + bias."""
    t, (x, y) = t0, p0
    for _ in range(round(seconds / DT)):
        vb.update(t, VehicleState.at([x, y, 1.0], [true_vel[0] + bias[0], true_vel[1] + bias[1], 0.0]))
        t, x, y = t + DT, x + true_vel[0] * DT, y + true_vel[1] * DT
    return t, (x, y)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.8), st.floats(-math.pi, math.pi), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
def test_a_constant_bias_is_found_and_corrected_beyond_the_deadband(size: float, angle: float, vx: float,
                                                                    vy: float) -> None:
    vb = VelocityBias(0.5, 0.1, 0.5)
    b = (size * math.cos(angle), size * math.sin(angle))
    _fly_estimate(vb, (vx, vy), b, 1.0)
    bx, by = vb.bias()
    assert math.hypot(bx - b[0], by - b[1]) < 1e-6
    corr = vb.correction()
    if size <= 0.1 + 1e-6:
        assert corr is None or float(np.hypot(*corr[:2])) < 1e-5
    else:
        assert corr is not None and corr[2] == 0.0
        assert abs(float(np.hypot(*corr[:2])) - min(size - 0.1, 0.5)) < 1e-6
        assert corr[0] * b[0] + corr[1] * b[1] > 0              # along the bias: sent on top of the velocity


def test_an_estimate_that_agrees_with_itself_changes_nothing() -> None:
    vb = VelocityBias(0.5, 0.1, 0.5)
    _fly_estimate(vb, (1.2, -0.4), (0.0, 0.0), 2.0)
    assert vb.correction() is None


def test_a_healthy_drifting_estimate_is_flown_as_it_is_at_the_defaults() -> None:
    """The bridge's estimator model (a wandering position, an unbiased velocity, a little noise) seen at 50 Hz
    along a 1.5 m/s flight and a hover: at the default window and deadband the correction stays (almost) silent,
    so a healthy EKF is not steered; a 0.1 m/s deadband would have corrected its noise."""
    c = CruiseConfig()
    for seed in range(4):
        for speed in (1.5, 0.0):
            est, dt = Estimator(EstimatorConfig(), 1 / 250, seed), 1 / 250
            vb = VelocityBias(c.bias_window_s, c.bias_deadband_mps, c.bias_max_mps)
            loose = VelocityBias(c.bias_window_s, 0.1, c.bias_max_mps)
            fired, loose_fired, worst = 0, 0, 0.0
            for k in range(250 * 40):
                p, v = est.step((0.0, speed * k * dt, 1.0), (0.0, speed, 0.0))
                if k % 5:
                    continue
                state = VehicleState.at(p, v, t_s=k * dt)
                vb.update(k * dt, state)
                loose.update(k * dt, state)
                corr = vb.correction()
                if corr is not None and np.any(corr):
                    fired += 1
                    worst = max(worst, float(np.hypot(*corr[:2])))
                loose_fired += loose.correction() is not None
            assert fired <= 20 and worst < 0.05, (seed, speed, fired, worst)   # of 2000 ticks
            assert loose_fired > 2 * fired


def test_a_reset_of_the_position_is_not_taken_for_a_bias() -> None:
    vb = VelocityBias(0.5, 0.1, 0.5)
    t, (x, y) = _fly_estimate(vb, (1.0, 0.0), (0.0, 0.0), 1.0)
    _fly_estimate(vb, (1.0, 0.0), (0.0, 0.0), 1.0, t, (x + 3.0 * JUMP_MPS * 0.5, y))   # the estimate jumps
    assert vb.correction() is None


def test_a_gap_in_the_stream_starts_the_comparison_again() -> None:
    vb = VelocityBias(0.5, 0.1, 0.5)
    t, p = _fly_estimate(vb, (0.0, 0.0), (0.4, 0.0), 1.0)
    assert vb.correction() is not None
    vb.update(t + 2.0, VehicleState.at([p[0], p[1], 1.0], [0.4, 0.0, 0.0]))     # 2 s later: a new start
    assert vb.bias() == (0.0, 0.0) and vb.correction() is None


def _fly_biased_autopilot(window_s: float, bias_e_mps: float) -> float:
    """Guidance flying 10 m north in free space on an autopilot whose velocity estimate reads bias_e_mps east of
    the truth (its position is the truth): a PX4-like loop, velocity sent + 0.95 /s times the position error,
    followed with a 0.3 s lag by the estimated velocity. Returns the largest true east deviation."""
    af = load_airframe("ardrone2-indoor")
    cfg = GuidanceConfig(cruise=replace(CruiseConfig(), bias_window_s=window_s), tick_s=DT)
    g = Guidance(make_planner("apf-cc"), af, cfg)
    goal = np.array([0.0, 10.0, 1.5])
    p, v_est = np.array([0.0, 0.0, 1.5]), np.zeros(3)
    bias = np.array([bias_e_mps, 0.0, 0.0])
    prev: Setpoint | None = None
    worst, t = 0.0, 0.0
    while t < 20.0 and np.hypot(*(p - goal)[:2]) > 0.3:
        out = g.step(t, VehicleState.at(p, v_est, t_s=t), Obstacles(), goal, prev)
        assert isinstance(out, Command)
        prev = out.sp
        want = out.vel_mps + 0.95 * (out.pos_m - p)
        v_est = v_est + (want - v_est) * (DT / 0.3)
        p = p + (v_est - bias) * DT
        t += DT
        worst = max(worst, abs(float(p[0])))
    assert np.hypot(*(p - goal)[:2]) <= 0.3, "no arrival"
    return worst


def test_a_biased_velocity_estimate_is_flown_out_of_the_path() -> None:
    """0.4 m/s of bias (PX4 SIH's rms): without the correction the position loop alone holds the vehicle about
    bias / gain off its line; with it, about the deadband's share of that."""
    without, with_it = _fly_biased_autopilot(0.0, 0.4), _fly_biased_autopilot(CruiseConfig().bias_window_s, 0.4)
    assert without > 0.3
    assert with_it < 0.6 * without and with_it < 0.2
