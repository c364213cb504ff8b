"""Frame conversions: round trips and known values (property tests)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from companion.core import frames

finite = st.floats(-1e4, 1e4)
angle = st.floats(-math.pi, math.pi)


@given(st.tuples(finite, finite, finite))
def test_world_and_body_round_trips(v: tuple[float, float, float]) -> None:
    a = np.array(v)
    np.testing.assert_array_equal(frames.ned_to_enu(frames.enu_to_ned(a)), a)
    np.testing.assert_array_equal(frames.frd_to_flu(frames.flu_to_frd(a)), a)


def test_known_values() -> None:
    np.testing.assert_array_equal(frames.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frames.flu_to_frd(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])
    assert frames.yaw_enu_to_ned(0.0) == math.pi / 2          # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == 0.0          # facing north


@given(angle)
def test_yaw_round_trip(yaw: float) -> None:
    back = frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(yaw))
    assert abs(math.remainder(back - yaw, math.tau)) < 1e-12


def _same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    """q and -q are the same rotation."""
    return bool(abs(abs(float(np.dot(a, b))) - 1.0) < 1e-9)


@given(angle, st.floats(-1.4, 1.4), angle)
def test_attitude_conversion_matches_the_vector_maps(roll: float, pitch: float, yaw: float) -> None:
    q_enu = frames.euler_to_quat(roll, pitch, yaw)
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    assert _same_rotation(frames.quat_ned_frd_to_enu_flu(q_ned), q_enu)
    # a body vector rotated to the world agrees in both conventions
    v_flu = np.array([0.3, -0.2, 0.9])

    def rot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        qv = np.concatenate([[0.0], v])
        return frames.quat_mul(frames.quat_mul(q, qv), frames.quat_conj(q))[1:]

    world_enu = rot(q_enu, v_flu)
    world_ned = rot(q_ned, frames.flu_to_frd(v_flu))
    np.testing.assert_allclose(frames.enu_to_ned(world_enu), world_ned, atol=1e-9)
    r, p, y = frames.quat_to_euler(q_enu)
    assert _same_rotation(frames.euler_to_quat(r, p, y), q_enu)
    _, _, yaw_ned = frames.quat_to_euler(q_ned)
    assert abs(math.remainder(yaw_ned - frames.yaw_enu_to_ned(yaw), math.tau)) < 1e-9


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda c: sum(x * x for x in c) > 1e-3))
def test_scalar_attitude_conversion_equals_the_array_one(c: list[float]) -> None:
    q = np.array(c) / math.sqrt(sum(x * x for x in c))
    got = np.array(frames.quat_enu_flu_to_ned_frd_scalar(*q.tolist()))
    assert _same_rotation(got, frames.quat_enu_flu_to_ned_frd(q))     # the sign may differ where w + z ~ 0
    assert got[0] >= 0.0


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_scalar_vector_maps_equal_the_array_ones(x: float, y: float, z: float) -> None:
    v = np.array([x, y, z])
    np.testing.assert_array_equal(frames.enu_to_ned_xyz(x, y, z), frames.enu_to_ned(v))
    np.testing.assert_array_equal(frames.flu_to_frd_xyz(x, y, z), frames.flu_to_frd(v))
    assert frames.ned_to_enu_xyz(*frames.enu_to_ned_xyz(x, y, z)) == (x, y, z)


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda c: sum(x * x for x in c) > 1e-3))
def test_scalar_attitude_conversion_back_equals_the_array_one_and_round_trips(c: list[float]) -> None:
    q = np.array(c) / math.sqrt(sum(x * x for x in c))
    got = np.array(frames.quat_ned_frd_to_enu_flu_scalar(*q.tolist()))
    assert _same_rotation(got, frames.quat_ned_frd_to_enu_flu(q))
    assert got[0] >= 0.0
    back = np.array(frames.quat_enu_flu_to_ned_frd_scalar(*got.tolist()))
    assert _same_rotation(back, q)
