"""A pinhole depth camera's geometry, shared by the simulated camera (hil_bridge) and the service's depth input.

Frames: a camera's optical frame is ROS's (x right, y down, z forward, REP-103's `_optical_frame`); its mount
is given in the vehicle's body frame, FLU (x forward, y left, z up, as ROS's base_link), as a position in metres
and roll, pitch, yaw in degrees about the body's fixed x, y, z axes (ROS's static transform order: yaw, then
pitch, then roll, applied to the camera link, whose x looks out of the lens). A pitch of +10 degrees
tilts the camera 10 degrees down, a yaw of +90 points it to the left.

Intrinsics are CameraInfo's K: fx, fy, cx, cy in pixels, pixel (u, v) at column u and row v, the principal
point at ((width - 1) / 2, (height - 1) / 2) when it is centred. Depth is the distance along the optical axis
(z), not along the ray, as depth cameras report it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.state import FloatArray

# body FLU = OPTICAL_TO_LINK @ optical: the lens's axis (optical z) is the link's x, optical x (right) its -y,
# optical y (down) its -z
OPTICAL_TO_LINK = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """The rotation (3, 3) Rz(yaw) Ry(pitch) Rx(roll): a mount's, from the camera link to the body."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def optical_to_body(mount_rpy_deg: tuple[float, float, float]) -> FloatArray:
    """The rotation (3, 3) that takes optical-frame vectors into the body frame (FLU) for a mount's angles."""
    r, p, y = (math.radians(a) for a in mount_rpy_deg)
    out: FloatArray = rpy_matrix(r, p, y) @ OPTICAL_TO_LINK
    return out


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """A pinhole camera's image size (pixels) and K's focal lengths and principal point (pixels)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_deg: float, vfov_deg: float) -> Intrinsics:
        """A centred camera whose image spans hfov_deg across and vfov_deg down (edge to edge)."""
        fx = (width_px / 2) / math.tan(math.radians(hfov_deg) / 2)
        fy = (height_px / 2) / math.tan(math.radians(vfov_deg) / 2)
        return cls(width_px, height_px, fx, fy, (width_px - 1) / 2, (height_px - 1) / 2)

    def decimated(self, factor: int) -> Intrinsics:
        """The camera as a decimation filter of `factor` leaves it: every factor x factor block one pixel,
        K scaled with it (as realsense-ros's decimation filter publishes its CameraInfo)."""
        w, h = self.width_px // factor, self.height_px // factor
        s = 1.0 / factor
        return Intrinsics(w, h, self.fx_px * s, self.fy_px * s, (self.cx_px + 0.5) * s - 0.5,
                          (self.cy_px + 0.5) * s - 0.5)

    @property
    def k(self) -> tuple[float, ...]:
        """CameraInfo's K, row-major (9,)."""
        return (self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0)

    def valid(self) -> bool:
        """Whether K can deproject: a positive size, positive finite focal lengths, a finite principal point."""
        f = (self.fx_px, self.fy_px, self.cx_px, self.cy_px)
        return self.width_px > 0 and self.height_px > 0 and all(math.isfinite(v) for v in f) \
            and self.fx_px > 0 and self.fy_px > 0

    def rays(self, stride: int = 1) -> FloatArray:
        """The optical-frame direction (x/z, y/z, 1) of every stride-th pixel in each direction,
        (ceil(height / stride), ceil(width / stride), 3): a depth z there is the point z times it."""
        u = np.arange(0, self.width_px, stride, dtype=np.float64)
        v = np.arange(0, self.height_px, stride, dtype=np.float64)
        out = np.empty((len(v), len(u), 3))
        out[..., 0] = ((u - self.cx_px) / self.fx_px)[None, :]
        out[..., 1] = ((v - self.cy_px) / self.fy_px)[:, None]
        out[..., 2] = 1.0
        return out


def deproject(depth_m: FloatArray, intr: Intrinsics, stride: int, min_m: float, max_m: float) -> FloatArray:
    """Optical-frame points (K, 3) of every stride-th pixel of a depth image (height, width; metres) whose depth
    lies in [min_m, max_m]; 0, NaN and depths outside the range are no return."""
    d = depth_m[::stride, ::stride]
    rays = intr.rays(stride)[: d.shape[0], : d.shape[1]]
    ok = (d >= min_m) & (d <= max_m)                       # NaN compares false: no return
    out: FloatArray = rays[ok] * d[ok][:, None]
    return out
