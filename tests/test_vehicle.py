"""One vehicle model: the autopilot's loops (companion.vehicle.loops) and their batched torch mirror agree,
and the loops do what the firmware promises (limits, pull back, mixer priorities)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.vehicle import batched, loops
from companion.vehicle.airframe import GRAVITY_MPS2, airframe_names, load_airframe
from companion.vehicle.loops import MIN_COS_TILT, Mixer
from companion.vehicle.model import AttitudeCommand, PositionController, QuadModel

AF = load_airframe()
TILT = AF.max_tilt_rad
MIXER = Mixer.of(AF)
CPU = torch.device("cpu")

angle = st.floats(-0.6, 0.6)
rate = st.floats(-4.0, 4.0)
speed = st.floats(-3.0, 3.0)
torque = st.floats(-0.2, 0.2)
collective = st.floats(-2.0, 8.0)
torch_property = settings(deadline=None)        # torch's first calls and a loaded machine outrun the 200 ms default


def _t(*cols: list[float]) -> torch.Tensor:
    return torch.tensor(list(zip(*cols, strict=True)), dtype=torch.float64)


@given(st.lists(st.tuples(angle, angle, angle, angle), min_size=1, max_size=32))
@torch_property
def test_attitude_loop_scalar_equals_batched(rows: list[tuple[float, float, float, float]]) -> None:
    cmd = torch.tensor([r[:2] for r in rows], dtype=torch.float64)
    att = torch.tensor([r[2:] for r in rows], dtype=torch.float64)
    got = batched.attitude_rates(cmd, att, TILT).tolist()
    for (rc, pc, roll, pitch), b in zip(rows, got, strict=True):
        assert loops.attitude_rates(rc, pc, roll, pitch, TILT) == pytest.approx(tuple(b), abs=1e-12)


@given(st.lists(st.tuples(rate, rate, angle, angle), min_size=1, max_size=32))
@torch_property
def test_tilt_pull_back_scalar_equals_batched(rows: list[tuple[float, float, float, float]]) -> None:
    cmd = torch.tensor([r[:2] for r in rows], dtype=torch.float64)
    att = torch.tensor([r[2:] for r in rows], dtype=torch.float64)
    got = batched.pull_back(cmd, att, TILT).tolist()
    for (p, q, roll, pitch), b in zip(rows, got, strict=True):
        assert (loops.pull_back(p, roll, TILT), loops.pull_back(q, pitch, TILT)) == pytest.approx(tuple(b), abs=1e-12)


@given(rate, angle)
def test_pull_back_never_tilts_further_past_the_limit(cmd: float, angle_rad: float) -> None:
    out = loops.pull_back(cmd, angle_rad, TILT)
    if abs(angle_rad) < TILT or cmd * angle_rad <= 0:
        assert out == cmd                                      # inside the limit, or turning back: untouched
    else:
        assert out * angle_rad <= 0                            # past it: back towards the limit, at the loop's gain
        assert out == pytest.approx(loops.ATTITUDE_GAIN_PER_S * (math.copysign(TILT, angle_rad) - angle_rad))


@given(st.lists(st.tuples(speed, speed, st.floats(0.0, 1.0)), min_size=1, max_size=32))
@torch_property
def test_vertical_speed_loop_scalar_equals_batched(rows: list[tuple[float, float, float]]) -> None:
    cmd, vz, cos_tilt = (torch.tensor(c, dtype=torch.float64) for c in zip(*rows, strict=True))
    got = batched.climb_thrust_n(cmd, vz, cos_tilt, AF).tolist()
    for (c, v, k), b in zip(rows, got, strict=True):
        assert loops.collective_n(c, v, k, AF, AF.max_vz_mps) == pytest.approx(b, rel=1e-12, abs=1e-12)


@given(speed, speed, st.floats(0.0, 1.0))
def test_vertical_speed_loop_limits_and_floor(cmd: float, vz: float, cos_tilt: float) -> None:
    t = loops.collective_n(cmd, vz, cos_tilt, AF, 0.5)
    assert 0.0 <= t <= AF.max_thrust_n
    vz_c = max(-0.5, min(0.5, cmd))
    raw = AF.mass_kg * (GRAVITY_MPS2 + AF.vz_gain_per_s * (vz_c - vz)) / max(cos_tilt, MIN_COS_TILT)
    assert t == pytest.approx(min(max(raw, 0.0), AF.max_thrust_n))


def test_hover_collective_is_the_weight_and_climbing_asks_for_more() -> None:
    hover = loops.collective_n(0.0, 0.0, 1.0, AF, AF.max_vz_mps)
    assert hover == pytest.approx(AF.mass_kg * GRAVITY_MPS2)
    assert loops.collective_n(0.5, 0.0, 1.0, AF, AF.max_vz_mps) > hover
    assert loops.collective_n(0.0, 0.0, math.cos(TILT) ** 2, AF, AF.max_vz_mps) > hover   # tilted: compensated


@pytest.mark.parametrize("name", airframe_names())
def test_the_cos_floor_never_engages_within_the_tilt_limit(name: str) -> None:
    """The harness's model once floored cos(tilt) at 0.2, the bridge at 0.3: within the tilt limit the
    product cos(roll) cos(pitch) stays above both, so one floor flies every airframe the same."""
    af = load_airframe(name)
    assert math.cos(af.max_tilt_rad) ** 2 > MIN_COS_TILT
    m = QuadModel(af, np.array([0.0, 0.0, 1.0]))
    ctrl = PositionController(af)
    worst = 1.0
    for k in range(240 * 3):
        target = np.array([30.0, -30.0, 10.0]) if k < 360 else np.array([-30.0, 30.0, -10.0])
        m.step(ctrl.command(m, target, None, 1 / 240), 1 / 240)
        worst = min(worst, math.cos(m.roll) * math.cos(m.pitch))
    assert worst > MIN_COS_TILT
    assert worst < math.cos(af.max_tilt_rad) + 1e-3          # the limit was flown


@given(st.lists(st.tuples(rate, rate, rate, rate, rate, rate), min_size=1, max_size=32))
@torch_property
def test_rate_loop_scalar_equals_batched(rows: list[tuple[float, ...]]) -> None:
    sp = torch.tensor([r[:3] for r in rows], dtype=torch.float64)
    w = torch.tensor([r[3:] for r in rows], dtype=torch.float64)
    inertia = batched._constants(AF, torch.float64, CPU)[2]
    got = batched.rate_torque_nm(inertia, sp, w).tolist()
    for r, b in zip(rows, got, strict=True):
        assert loops.rate_torque_nm(AF.inertia_kgm2, r[:3], r[3:]) == pytest.approx(tuple(b), abs=1e-12)


@given(st.lists(st.tuples(collective, torque, torque, torque), min_size=1, max_size=32))
@torch_property
def test_mixer_scalar_equals_batched(rows: list[tuple[float, float, float, float]]) -> None:
    c = torch.tensor([r[0] for r in rows], dtype=torch.float64)
    tq = torch.tensor([r[1:] for r in rows], dtype=torch.float64)
    got = batched.allocate(c, tq, AF).tolist()
    for r, b in zip(rows, got, strict=True):
        assert MIXER.allocate(r[0], r[1:]) == pytest.approx(b, abs=1e-12)


@given(st.lists(st.tuples(*[st.floats(0.0, AF.max_thrust_per_motor_n)] * 4), min_size=1, max_size=32))
@torch_property
def test_mixer_forward_map_scalar_equals_batched(rows: list[tuple[float, float, float, float]]) -> None:
    got = (torch.tensor(rows, dtype=torch.float64) @ batched._constants(AF, torch.float64, CPU)[0]).tolist()
    for r, b in zip(rows, got, strict=True):
        assert MIXER.wrench(r) == pytest.approx(tuple(b), abs=1e-12)


@given(collective, torque, torque, torque)
def test_allocation_keeps_attitude_first(c: float, tx: float, ty: float, tz: float) -> None:
    motors = MIXER.allocate(c, (tx, ty, tz))
    top = AF.max_thrust_per_motor_n
    assert all(0.0 <= m <= top for m in motors)
    unmixed = [a * 0.0 + b * tx + d * ty + e * tz for a, b, d, e in MIXER.unmix_rows]   # the torques' part
    if max(unmixed) - min(unmixed) <= top:
        # the torque differences fit: they survive exactly, only the collective part moved
        _, *got = MIXER.wrench(motors)
        assert got == pytest.approx([tx, ty, tz], abs=1e-9)
        if all(0.0 <= a * min(max(c, 0.0), AF.max_thrust_n) + u <= top
               for (a, *_), u in zip(MIXER.unmix_rows, unmixed, strict=True)):
            assert MIXER.wrench(motors)[0] == pytest.approx(min(max(c, 0.0), AF.max_thrust_n), abs=1e-9)


@given(st.lists(st.tuples(rate, rate, angle, angle, rate, rate, rate, collective), min_size=1, max_size=16))
@settings(max_examples=50, deadline=None)
def test_batched_step_runs_the_scalar_firmware(rows: list[tuple[float, ...]]) -> None:
    """One step of the training dynamics drives its motors towards what the scalar loops command:
    pull back -> rate loop (yaw rate held at zero) -> mixer, through the motors' lag."""
    b = len(rows)
    cmd = _t([r[0] for r in rows], [r[1] for r in rows])
    att = _t([r[2] for r in rows], [r[3] for r in rows], [0.0] * b)
    omega = _t([r[4] for r in rows], [r[5] for r in rows], [r[6] for r in rows])
    s = batched.RateState(torch.zeros(b, 3, dtype=torch.float64), torch.zeros(b, 3, dtype=torch.float64), att,
                          omega, torch.full((b, 4), 0.5, dtype=torch.float64))
    thrust = torch.tensor([r[7] for r in rows], dtype=torch.float64)
    dt = 1 / 240
    got = batched.step(s, cmd, thrust, AF, dt).motors.tolist()
    alpha = dt / (AF.motor_time_constant_s + dt)
    for r, m in zip(rows, got, strict=True):
        sp = (loops.pull_back(r[0], r[2], TILT), loops.pull_back(r[1], r[3], TILT), 0.0)
        want = MIXER.allocate(r[7], loops.rate_torque_nm(AF.inertia_kgm2, sp, r[4:7]))
        assert m == pytest.approx([0.5 + (w - 0.5) * alpha for w in want], abs=1e-12)


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 10.0))
def test_clip_is_min_max(v: float, limit: float) -> None:
    want = max(-limit, min(limit, v))
    assert loops.clip(v, limit) == want or (math.isnan(want) and math.isnan(loops.clip(v, limit)))


def test_the_harness_model_flies_the_shared_vertical_speed_loop() -> None:
    """QuadModel's thrust converges on loops.collective_n's command at its own attitude and climb rate, and
    tilted or not it settles where the loop's gain balances drag: vz = k vz_max / (k + drag)."""
    m = QuadModel(AF, np.array([0.0, 0.0, 1.0]))
    cmd = AttitudeCommand(0.1, -0.05, 2.0, 0.0)              # climb faster than the limit allows
    for _ in range(240 * 4):
        m.step(cmd, 1 / 240)
    want = loops.collective_n(2.0, m.vel[2], math.cos(m.roll) * math.cos(m.pitch), AF, AF.max_vz_mps)
    assert m.thrust_n == pytest.approx(want, rel=1e-4)
    k = AF.vz_gain_per_s
    assert m.vel[2] == pytest.approx(k * AF.max_vz_mps / (k + AF.linear_drag_per_s), rel=1e-4)


def _allocate_by_the_builtins(mx: Mixer, collective_n: float, torque_nm: tuple[float, float, float]) -> list[float]:
    """Mixer.allocate as first written (list comprehensions and min/max): the unrolled one must equal it."""
    top_c = mx.max_collective_n              # the collective's clip (unchanged: a NaN passes it)
    c = 0.0 if collective_n < 0.0 else collective_n
    c = top_c if top_c < c else c
    tx, ty, tz = torque_nm
    cmd = [a * c + b * tx + d * ty + e * tz for a, b, d, e in mx.unmix_rows]
    top = mx.max_per_motor_n
    hi, lo = max(cmd), min(cmd)
    if hi - lo > top:
        mean = sum(cmd) / 4.0
        scale = top / (hi - lo)
        cmd = [mean + (m - mean) * scale for m in cmd]
        hi, lo = max(cmd), min(cmd)
    shift = hi - top if hi > top else lo if lo < 0.0 else 0.0
    return [min(max(m - shift, 0.0), top) for m in cmd]


_ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=400, deadline=None)
@example(c=math.nan, t=(0.0, 0.0, 0.0))
@example(c=1.0, t=(math.nan, 0.0, 0.0))
@example(c=math.inf, t=(0.0, -math.inf, 0.0))
@example(c=2.0, t=(0.4, -0.4, 0.09))          # saturated: the torques scaled about the mean
@example(c=0.0, t=(-0.0, 0.0, -0.0))
@given(c=st.one_of(st.floats(-1.0, 10.0), _ANY), t=st.tuples(st.one_of(st.floats(-0.5, 0.5), _ANY),
                                                           st.one_of(st.floats(-0.5, 0.5), _ANY),
                                                           st.one_of(st.floats(-0.1, 0.1), _ANY)))
def test_the_unrolled_mixer_allocates_as_the_builtins_do(c: float, t: tuple[float, float, float]) -> None:
    got, want = MIXER.allocate(c, t), _allocate_by_the_builtins(MIXER, c, t)
    assert [repr(v) for v in got] == [repr(v) for v in want]      # to the bit, NaN and the sign of zero included
