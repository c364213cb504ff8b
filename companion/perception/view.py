"""What a depth camera's last frame saw, as a region of the world: the clearance guard's bound on flying into
space that was not seen (companion.guidance.guard).

The region is the camera's view frustum as it was pointed at the frame (its lens centre and orientation in the
world), cut at the depth seen: the image is split into at most VIEW_ROWS x VIEW_COLS cells (about 3 degrees
each at a D435's field of view) and each cell is seen as far as its nearest return (depth along the optical
axis), or to `max_range_m` where it has none (a pixel without depth is nothing within range, as a reading at
the sensor's maximum is elsewhere in the service). `seen_m(pos, dir)` is how far a straight line runs through
the region before it first leaves it, sampled every RAY_STEP_M: 0 for a direction outside the view, the distance
to the cut for one within it. The line starts where the lens is now (the vehicle's position plus the lens's
offset from it at the frame), so a vehicle that has not moved sees its whole view and the lens's few centimetres
of parallax from the vehicle's centre are left to the guard's radius and margin; a ball of APEX_SLACK_M about
the lens counts as seen, so that a vehicle drifting a little behind the lens still sees ahead. A view of
nothing (no frame yet) has seen nothing in any direction.

`SeenSpace` holds the views of the recent frames together (`[perception.depth] seen_memory_s`): a line is seen
as far as the view that sees it furthest. A forward camera's older frames, taken from further back, cover the
space beside where the vehicle is now (a D435's 87 degrees, from 1 m back, reach 0.95 m to either side), so the
vehicle can step aside without first yawing toward the side. Standing obstacles do not move into
space once seen free; moving ones are the tracker's, remembered as long.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.core.camera import Intrinsics, optical_to_body
from companion.core.state import FloatArray

VIEW_ROWS = 20
VIEW_COLS = 32
RAY_STEP_M = 0.05
MAX_RAY_SAMPLES = 2048     # a line is followed at most this far (102 m at RAY_STEP_M)
APEX_SLACK_M = 0.1


@dataclass(frozen=True, slots=True)
class SeenView:
    """The region a frame saw (see the module's docstring). centre_m: the lens in the world (ENU); lens_m: its
    offset from the vehicle's centre then (world axes); world_to_optical (3, 3): world vectors into the optical
    frame; depth_m (rows, cols): how deep each cell was seen (empty: nothing seen anywhere)."""

    centre_m: FloatArray
    lens_m: FloatArray
    world_to_optical: FloatArray
    intr: Intrinsics
    depth_m: FloatArray
    max_range_m: float

    @classmethod
    def nothing(cls) -> SeenView:
        """The view before the first frame: nothing seen in any direction."""
        return cls(np.zeros(3), np.zeros(3), np.eye(3), Intrinsics(1, 1, 1.0, 1.0, 0.0, 0.0), np.zeros((0, 0)), 0.0)

    @classmethod
    def of_frame(cls, depth_m: FloatArray, intr: Intrinsics, stride: int, pos_m: FloatArray, body_to_world: FloatArray,
                 mount_m: tuple[float, float, float], mount_rpy_deg: tuple[float, float, float],
                 max_range_m: float) -> SeenView:
        """The region a depth image (height, width; metres, 0 or NaN no depth) saw from the vehicle at pos_m
        with attitude body_to_world (3, 3), its every stride-th pixel in each direction read."""
        h, w = depth_m.shape
        d = depth_m[::stride, ::stride]
        rows, cols = min(VIEW_ROWS, d.shape[0]), min(VIEW_COLS, d.shape[1])
        ri = (np.arange(d.shape[0]) * stride * rows) // h
        ci = (np.arange(d.shape[1]) * stride * cols) // w
        ok = d > 0                                   # NaN compares false: no depth
        val = np.where(ok, np.minimum(np.where(ok, d, 0.0), max_range_m), np.inf)
        grid = np.full((rows, cols), np.inf)
        np.minimum.at(grid, (np.broadcast_to(ri[:, None], d.shape), np.broadcast_to(ci[None, :], d.shape)), val)
        grid[np.isinf(grid)] = max_range_m
        body_to_optical = optical_to_body(mount_rpy_deg).T
        lens = body_to_world @ np.asarray(mount_m, dtype=np.float64)
        return cls(np.asarray(pos_m, dtype=np.float64) + lens, lens, body_to_optical @ body_to_world.T, intr, grid,
                   float(max_range_m))

    def seen_m(self, pos_m: FloatArray, dir_unit: FloatArray) -> float:
        """How far the line from pos_m along the unit direction runs through the seen region (m)."""
        if not self.depth_m.size:
            return 0.0
        start = pos_m + self.lens_m - self.centre_m
        n = min(MAX_RAY_SAMPLES, math.ceil((self.max_range_m + float(np.sqrt(start @ start))) / RAY_STEP_M) + 1)
        s = np.arange(1, n + 1) * RAY_STEP_M
        rel = start[None, :] + s[:, None] * dir_unit[None, :]
        near = np.einsum("ij,ij->i", rel, rel) <= APEX_SLACK_M * APEX_SLACK_M
        o = rel @ self.world_to_optical.T
        z = o[:, 2]
        ahead = z > 1e-9
        zs = np.where(ahead, z, 1.0)
        i = self.intr
        u = i.fx_px * o[:, 0] / zs + i.cx_px + 0.5           # from the image's left edge, in pixels
        v = i.fy_px * o[:, 1] / zs + i.cy_px + 0.5
        rows, cols = self.depth_m.shape
        inside = ahead & (u >= 0) & (u < i.width_px) & (v >= 0) & (v < i.height_px)
        r = np.clip((np.where(inside, v, 0.0) * rows) // i.height_px, 0, rows - 1).astype(np.intp)
        c = np.clip((np.where(inside, u, 0.0) * cols) // i.width_px, 0, cols - 1).astype(np.intp)
        seen = near | (inside & (z <= self.depth_m[r, c]))
        unseen = np.flatnonzero(~seen)
        if not len(unseen):
            return float(s[-1])
        k = int(unseen[0])
        return float(s[k - 1]) if k > 0 else 0.0


class Sight(Protocol):
    """What the guard asks of a limited field of view: how far a line from pos_m along dir_unit was seen."""

    def seen_m(self, pos_m: FloatArray, dir_unit: FloatArray) -> float: ...


class SeenSpace:
    """The views of the frames of the last `memory_s` together: the newest always, older ones at least
    `every_s` apart (so at most about memory_s / every_s + 1 views are asked). memory_s 0: the newest alone."""

    __slots__ = ("_kept", "_newest", "every_s", "memory_s")

    def __init__(self, memory_s: float = 1.0, every_s: float = 0.25) -> None:
        self.memory_s, self.every_s = float(memory_s), float(every_s)
        self._kept: deque[tuple[float, SeenView]] = deque()      # (taken at, view), oldest first
        self._newest: SeenView = SeenView.nothing()

    def add(self, t_s: float, view: SeenView) -> None:
        """A frame's view, taken at t_s (the service's clock)."""
        self._newest = view
        kept = self._kept
        if self.memory_s > 0 and (not kept or t_s - kept[-1][0] >= self.every_s):
            kept.append((t_s, view))
        while kept and t_s - kept[0][0] > self.memory_s:
            kept.popleft()

    @property
    def views(self) -> list[SeenView]:
        """The views asked, the newest last."""
        return [v for _, v in self._kept if v is not self._newest] + [self._newest]

    def seen_m(self, pos_m: FloatArray, dir_unit: FloatArray) -> float:
        """How far the line from pos_m along the unit direction runs through one of the views (m)."""
        return max(v.seen_m(pos_m, dir_unit) for v in self.views)
