"""The one place that converts between the project's frames and MAVLink's.

World: ENU inside the project (x east, y north, z up) and NED on MAVLink (x north, y east, z down):
(x_n, y_n, z_n) = (y_e, x_e, -z_e), an involution. Body: FLU inside, FRD on MAVLink:
(x, y, z)_frd = (x, -y, -z)_flu. Heading: ENU yaw is counter-clockwise from east, NED yaw clockwise
from north: yaw_ned = pi/2 - yaw_enu (wrapped to (-pi, pi]). Quaternions are (w, x, y, z).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.core.state import FloatArray

_SWAP_IDX = np.array([1, 0, 2])                # ENU <-> NED: swap x and y, negate z
_SWAP_SIGN = np.array([1.0, 1.0, -1.0])
_FLIP = np.array([1.0, -1.0, -1.0])                                       # FLU <-> FRD
# q_ned_frd = Q_ENU_NED^-1 * q_enu_flu * Q_FLU_FRD with the fixed frame rotations below
_Q_NED_TO_ENU = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])     # 180 deg about (1, 1, 0)/sqrt2
_Q_FRD_TO_FLU = np.array([0.0, 1.0, 0.0, 0.0])                          # 180 deg about x


def enu_to_ned(v: FloatArray) -> FloatArray:
    """Vector(s) (..., 3) from ENU to NED; also NED to ENU (the map is its own inverse).

    Axes are swapped and negated, not multiplied by a matrix, so a NaN axis (a setpoint axis that is
    not commanded) stays on its own axis."""
    a = np.asarray(v, dtype=np.float64)
    out: FloatArray = a[..., _SWAP_IDX] * _SWAP_SIGN
    return out


ned_to_enu = enu_to_ned


def enu_to_ned_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """enu_to_ned for three floats (hot paths: every state message, every setpoint); its own inverse."""
    return y, x, -z


ned_to_enu_xyz = enu_to_ned_xyz


def norm_xyz(x: float, y: float, z: float) -> float:
    """|(x, y, z)| exactly as np.linalg.norm computes it for a (3,) array (the square root of its dot product with
    itself, summed (x x + y y) + z z), on floats: the per-tick vectors of the cruise governor and the escape."""
    return math.sqrt((x * x + y * y) + z * z)


def flu_to_frd_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """flu_to_frd for three floats; its own inverse."""
    return x, -y, -z


def flu_to_frd(v: FloatArray) -> FloatArray:
    """Body vector(s) (..., 3) from FLU to FRD; also FRD to FLU."""
    out: FloatArray = np.asarray(v, dtype=np.float64) * _FLIP
    return out


frd_to_flu = flu_to_frd


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """Heading: ENU (CCW from east) <-> NED (CW from north); its own inverse."""
    return math.remainder(math.pi / 2 - yaw_rad, math.tau)


yaw_ned_to_enu = yaw_enu_to_ned


def quat_mul(a: FloatArray, b: FloatArray) -> FloatArray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def quat_conj(q: FloatArray) -> FloatArray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_enu_flu_to_ned_frd(q: FloatArray) -> FloatArray:
    """Attitude of body FLU in world ENU -> attitude of body FRD in world NED (w, x, y, z)."""
    out = quat_mul(quat_conj(_Q_NED_TO_ENU), quat_mul(np.asarray(q, dtype=np.float64), _Q_FRD_TO_FLU))
    return out if out[0] >= 0 else -out


def quat_enu_flu_to_ned_frd_scalar(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """quat_enu_flu_to_ned_frd written out for four floats (a hot path: every state message).

    conj(q_ned_enu) * q * q_frd_flu expands to sqrt(1/2) (w + z, x + y, x - y, w - z).
    """
    s = math.sqrt(0.5) if w + z >= 0 else -math.sqrt(0.5)
    return s * (w + z), s * (x + y), s * (x - y), s * (w - z)


def quat_ned_frd_to_enu_flu_scalar(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """quat_ned_frd_to_enu_flu written out for four floats (every ATTITUDE_QUATERNION the service reads).

    q_ned_enu * q * conj(q_frd_flu) expands to the same sqrt(1/2) (w + z, x + y, x - y, w - z) as the
    other direction: the change of both frames is its own inverse. The sign makes w >= 0.
    """
    s = math.sqrt(0.5) if w + z >= 0 else -math.sqrt(0.5)
    return s * (w + z), s * (x + y), s * (x - y), s * (w - z)


def quat_ned_frd_to_enu_flu(q: FloatArray) -> FloatArray:
    out = quat_mul(_Q_NED_TO_ENU, quat_mul(np.asarray(q, dtype=np.float64), quat_conj(_Q_FRD_TO_FLU)))
    return out if out[0] >= 0 else -out


def quat_to_rows(w: float, x: float, y: float, z: float) -> list[list[float]]:
    """Rotation matrix of a unit quaternion (w, x, y, z) as nested lists: scalar math for hot loops."""
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """(3, 3) rotation matrix of a unit quaternion (w, x, y, z): body FLU -> world ENU for q_enu_flu."""
    w, x, y, z = (float(c) for c in q)
    return np.array(quat_to_rows(w, x, y, z))


def quat_to_euler(q: FloatArray | Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a (w, x, y, z) quaternion, aerospace ZYX order."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
