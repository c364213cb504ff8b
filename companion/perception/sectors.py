"""A depth camera's frame in the autopilot's terms: the 72 sectors of an OBSTACLE_DISTANCE and the nearest
obstacles as OBSTACLE_DISTANCE_3D points (companion.service.forward sends them).

Sectors: SECTORS bins of SECTOR_DEG each, all the way round, bin i centred on i * SECTOR_DEG clockwise from the
vehicle's heading (MAV_FRAME_BODY_FRD, angle_offset 0, as PX4's collision prevention and ArduPilot's proximity
library read a bin's angle: its centre). A bin holds the horizontal distance to its nearest return in centimetres,
clipped to [min_cm, max_cm]; a bin with no return that lies wholly within the camera's horizontal field of view
is nothing seen (max_cm + 1, the spec's "no obstacle"); every other bin is UINT16_MAX ("unknown"), the space the
camera does not see. The camera is taken as level about its yaw: its horizontal field of view is the image's
left and right edges through K, turned by the mount's yaw.

Obstacles: the `n` clustered obstacles (bounding cylinders: centre, radius, half-height) that come nearest the
vehicle, each as the nearest of the frame's returns within it, in body FRD metres.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.core.camera import Intrinsics
from companion.core.state import FloatArray

SECTORS = 72
SECTOR_DEG = 360.0 / SECTORS
UINT16_MAX = 65535


def view_edges_deg(intr: Intrinsics, mount_yaw_deg: float) -> tuple[float, float]:
    """The clockwise bearings (degrees from the vehicle's heading) of the image's left and right edges."""
    left = math.degrees(math.atan2(intr.cx_px + 0.5, intr.fx_px))
    right = math.degrees(math.atan2(intr.width_px - 0.5 - intr.cx_px, intr.fx_px))
    return -mount_yaw_deg - left, -mount_yaw_deg + right


def sector_distances_cm(body_flu_m: FloatArray, edges_deg: tuple[float, float], min_cm: int,
                        max_cm: int) -> NDArray[np.uint16]:
    """The SECTORS bins (see the module's docstring) for returns (K, 3) in the body frame (FLU, from the
    vehicle's centre) seen by a camera whose view spans the clockwise bearings edges_deg."""
    out = np.full(SECTORS, UINT16_MAX, dtype=np.int64)
    centre = np.arange(SECTORS) * SECTOR_DEG
    lo, hi = edges_deg
    # a bin lies wholly within the view when both its edges do (bearings compared on the circle from lo)
    start = np.mod(centre - SECTOR_DEG / 2 - lo, 360.0)
    inside = start + SECTOR_DEG <= hi - lo
    out[inside] = max_cm + 1
    if len(body_flu_m):
        bearing = np.degrees(np.arctan2(-body_flu_m[:, 1], body_flu_m[:, 0]))        # clockwise: FRD
        idx = np.round(bearing / SECTOR_DEG).astype(np.int64) % SECTORS
        cm = np.clip(np.round(np.hypot(body_flu_m[:, 0], body_flu_m[:, 1]) * 100.0), min_cm, max_cm)
        nearest = np.full(SECTORS, np.inf)
        np.minimum.at(nearest, idx, cm)
        hit = np.isfinite(nearest)
        out[hit] = nearest[hit]
    return out.astype(np.uint16)


def nearest_obstacles_frd(centres_m: FloatArray, radii_m: FloatArray, half_height_m: FloatArray,
                          returns_m: FloatArray, pos_m: FloatArray, body_to_world: FloatArray, n: int) -> FloatArray:
    """The nearest n obstacles (<= n, 3), each as its return nearest the vehicle, body FRD, nearest first.
    Obstacles are bounding cylinders (world, ENU: centres, radii, half-heights); the n whose cylinders come
    nearest pos_m are taken, and each is placed at the nearest of the frame's returns (K, 3; world) within it,
    or, with none there, at its cylinder's point nearest the vehicle."""
    if not len(centres_m) or n <= 0:
        return np.zeros((0, 3))
    rel = centres_m - pos_m
    flat = np.hypot(rel[:, 0], rel[:, 1])
    scale = np.where(flat > 1e-9, np.maximum(flat - radii_m, 0.0) / np.maximum(flat, 1e-9), 0.0)
    near = np.empty_like(rel)
    near[:, :2] = rel[:, :2] * scale[:, None]
    near[:, 2] = np.clip(0.0, rel[:, 2] - half_height_m, rel[:, 2] + half_height_m)
    take = np.argsort(np.einsum("ij,ij->i", near, near), kind="stable")[:n]
    near = near[take]
    if len(returns_m):
        r = returns_m - pos_m                                                   # (K, 3)
        c = rel[take]                                                           # (n, 3)
        dxy = np.hypot(r[None, :, 0] - c[:, None, 0], r[None, :, 1] - c[:, None, 1])
        within = (dxy <= radii_m[take, None] + 1e-6) & \
            (np.abs(r[None, :, 2] - c[:, None, 2]) <= half_height_m[take, None] + 1e-6)       # (n, K)
        d2 = np.where(within, np.einsum("ij,ij->i", r, r)[None, :], np.inf)
        best = np.argmin(d2, axis=1)
        has = np.isfinite(d2[np.arange(len(take)), best])
        near[has] = r[best[has]]
    order = np.argsort(np.einsum("ij,ij->i", near, near), kind="stable")
    flu = near[order] @ body_to_world                   # world vectors into the body: R^T v, row-wise
    out: FloatArray = flu * np.array([1.0, -1.0, -1.0])  # FLU -> FRD
    return out
