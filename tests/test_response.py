"""What guidance brakes with: the most conservative of configured, read and measured responses, and the meter
that measures the vehicle's own in flight."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.guidance.response import BRAKE_FRACTION, Response, ResponseMeter, conservative, from_limits


def _fly_meter(delay_s: float, accel_mps2: float, seconds: float = 12.0, hz: float = 50.0) -> ResponseMeter:
    """A vehicle that follows its velocity command after delay_s at up to accel_mps2, asked for a new velocity
    (up to 2 m/s, often a stop) every 1.5 s; the meter hears each tick."""
    rng = np.random.default_rng(7)
    meter = ResponseMeter()
    dt = 1.0 / hz
    vel = np.zeros(2)
    queue: deque[tuple[float, np.ndarray]] = deque()
    cmd = np.zeros(2)
    active = np.zeros(2)
    for i in range(int(seconds * hz)):
        t = i * dt
        if i % int(1.5 * hz) == 0:
            cmd = np.zeros(2) if rng.random() < 0.4 else rng.uniform(-2.0, 2.0, 2)
        queue.append((t + delay_s, cmd.copy()))
        while queue and queue[0][0] <= t + 1e-9:
            active = queue.popleft()[1]
        step = active - vel
        n = float(np.linalg.norm(step))
        vel = vel + (step if n <= accel_mps2 * dt else step * (accel_mps2 * dt / n))
        meter.add(t, np.append(cmd, 0.0), np.append(vel, 0.0))
    return meter


@pytest.mark.parametrize("delay_s,accel", [(0.1, 3.0), (0.3, 2.0), (0.5, 4.0)])
def test_the_meter_finds_the_delay_and_the_deceleration(delay_s: float, accel: float) -> None:
    measured = _fly_meter(delay_s, accel).measure()
    assert measured is not None and measured.latency_from == "measured" and measured.decel_from == "measured"
    # the best-fitting delay holds the dead time and the time the acceleration limit takes to follow a step
    assert delay_s - 0.02 <= measured.latency_s <= delay_s + 2.0 / accel     # steps of up to ~3 m/s here
    assert measured.decel_mps2 == pytest.approx(BRAKE_FRACTION * accel, rel=0.15)


def test_a_vehicle_that_only_drifts_slower_now_and_then_still_shows_how_hard_it_brakes() -> None:
    """Asked to stop from 1.5 m/s eight times: twice it brakes at 3 m/s^2, six times it eases off at 0.1 m/s^2
    (as an autopilot does approaching a position target at its own pace). The noisy estimate adds +-0.05 m/s
    a tick. The meter reports what the vehicle showed it can do, not how gently it usually slowed."""
    rng = np.random.default_rng(3)
    meter, t, dt = ResponseMeter(), 0.0, 0.02
    for k in range(8):
        hard = k in (2, 5)
        v = 0.0
        for _ in range(100):                         # up to speed, asked for it
            v = min(1.5, v + 3.0 * dt)
            meter.add(t, np.array([1.5, 0, 0]), np.array([v + rng.normal(0, 0.05), 0, 0]))
            t += dt
        for _ in range(100):                         # asked to stop
            v = max(0.0, v - (3.0 if hard else 0.1) * dt)
            meter.add(t, np.zeros(3), np.array([v + rng.normal(0, 0.05), 0, 0]))
            t += dt
    measured = meter.measure()
    assert measured is not None and measured.decel_from == "measured"
    assert measured.decel_mps2 == pytest.approx(BRAKE_FRACTION * 3.0, rel=0.2)


def test_a_brake_called_off_before_the_vehicle_answered_shows_nothing() -> None:
    """At 1.5 m/s, asked again and again to ease off by 0.7 m/s for 0.4 s: a vehicle 0.5 s late never begins
    (ArduCopter's jerk-limited loop in GUIDED, flown by the cruise near a wall). Those asks say nothing of its
    deceleration, which stays unmeasured; two real stops at 2 m/s^2 then are what it reports."""
    meter, t, dt = ResponseMeter(), 0.0, 0.02
    rng = np.random.default_rng(5)
    for _ in range(12):
        for k in range(75):                                    # 1.1 s at speed, then 0.4 s asked 0.7 m/s less
            cmd = 0.8 if k >= 55 else 1.5
            meter.add(t, np.array([cmd, 0, 0]), np.array([1.5 + rng.normal(0, 0.03), 0, 0]))
            t += dt
    measured = meter.measure()
    assert measured is None or measured.decel_from == "none"
    for _ in range(2):
        v = 1.5
        for _ in range(100):
            meter.add(t, np.zeros(3), np.array([v, 0, 0]))
            v = max(0.0, v - 2.0 * dt)
            t += dt
        for _ in range(60):
            meter.add(t, np.array([1.5, 0, 0]), np.array([v, 0, 0]))
            v = min(1.5, v + 2.0 * dt)
            t += dt
    measured = meter.measure()
    assert measured is not None and measured.decel_from == "measured"
    assert measured.decel_mps2 == pytest.approx(BRAKE_FRACTION * 2.0, rel=0.15)


def test_the_meter_says_nothing_without_motion() -> None:
    meter = ResponseMeter()
    for i in range(200):
        meter.add(i * 0.02, np.zeros(3), np.zeros(3))
    assert meter.measure() is None
    meter.add(5.0, np.array([math.nan, 0, 0]), np.zeros(3))         # a non-finite sample is ignored
    assert meter.measure() is None


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 2.0), st.floats(0.05, 20.0), st.floats(0.1, 5.0)), min_size=1, max_size=4))
def test_conservative_is_never_bolder_than_any_source(parts: list[tuple[float, float, float]]) -> None:
    rs = [Response(lat, dec, gain, f"s{i}", f"s{i}") for i, (lat, dec, gain) in enumerate(parts)]
    c = conservative(*rs, None)
    assert all(c.latency_s >= r.latency_s and c.decel_mps2 <= r.decel_mps2 and c.pos_gain_per_s >= r.pos_gain_per_s
               for r in rs)
    assert c.latency_from in {r.latency_from for r in rs} and c.decel_from in {r.decel_from for r in rs}


def test_read_limits_brake_at_half_the_lower_limit() -> None:
    r = from_limits("px4", 3.0, math.radians(45), 1.8, 0.95)
    assert r is not None and r.decel_mps2 == pytest.approx(1.5) and r.latency_s == pytest.approx(0.1 + 1 / 1.8)
    tilt_bound = from_limits("px4", 30.0, math.radians(20), None, None)
    assert tilt_bound is not None and tilt_bound.decel_mps2 == pytest.approx(0.5 * 9.80665 * math.tan(math.radians(20)))
    assert from_limits("px4", None, None, 1.8, 0.95) is None
