"""Simulated rangefinders: ray casts batched through PyBullet's rayTestBatch.

- down: one beam straight down the body z axis (DISTANCE_SENSOR, orientation PITCH_270)
- scan: a horizontal 72-bin scanner, 5 deg bins clockwise from forward in body FRD (OBSTACLE_DISTANCE),
  range 40 m as the thesis's LIDAR-Lite 3; levelled (yaw only) unless `stabilised = false`
- up / forward: optional single beams (DISTANCE_SENSOR, PITCH_90 / NONE)
- scan3d: optional spherical grid; nearest point per sector (OBSTACLE_DISTANCE_3D) and the full
  range image (Zenoh)
Gaussian noise and dropout are per beam; a dropped beam reads as "no measurement".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from companion.core.fields import Checked, Rule, bounded
from companion.core.frames import euler_to_quat
from companion.core.state import FloatArray
from hil_bridge import rays

if TYPE_CHECKING:      # PyBullet loads with the simulation, not with the config (a clean error first)
    from hil_bridge.body import Body, RigidState
    from hil_bridge.physics import Physics


@dataclass(frozen=True, slots=True)
class SensorConfig(Checked):
    WHERE = "sensors"
    RULES = (  # no sector empty
        Rule("scan3d_sectors_az", lambda c: c.scan3d_sectors_az <= c.scan3d_az_bins,
             "must be at most scan3d_az_bins={scan3d_az_bins} (the bins it splits)"),
        Rule("scan3d_sectors_el", lambda c: c.scan3d_sectors_el <= c.scan3d_el_bins,
             "must be at most scan3d_el_bins={scan3d_el_bins} (the bins it splits)"),
    )

    rate_hz: float = bounded(20.0, 0, 1000, unit="Hz", lo_open=True)
    scan: bool = True            # the 360-degree scanner's OBSTACLE_DISTANCE is sent (false: a camera alone)
    scan_bins: int = bounded(72, 1, 72)
    scan_range_m: float = bounded(40.0, 0, 655, unit="m", lo_open=True)
    scan_min_m: float = bounded(0.1, 0, 655, unit="m")
    stabilised: bool = True
    down_range_m: float = bounded(8.0, 0, 655, unit="m", lo_open=True)
    up: bool = False
    forward: bool = False
    beam_range_m: float = bounded(8.0, 0, 655, unit="m", lo_open=True)
    scan3d: bool = False
    scan3d_az_bins: int = bounded(72, 4, 3600)
    scan3d_el_bins: int = bounded(36, 2, 1800)
    scan3d_range_m: float = bounded(20.0, 0, 655, unit="m", lo_open=True)
    scan3d_sectors_az: int = bounded(8, 1, math.inf)
    scan3d_sectors_el: int = bounded(3, 1, math.inf)
    noise_std_m: float = bounded(0.0, 0, 10, unit="m")
    dropout: float = bounded(0.0, 0, 1, hi_open=True)
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Scan:
    """One scan. Distances in metres; NaN means no return within range, -1 a dropped beam."""

    t_s: float
    scan_m: FloatArray                 # (bins,) horizontal, bin i at i * 360/bins deg clockwise from forward
    increment_deg: float
    down_m: float
    up_m: float | None = None
    forward_m: float | None = None
    points3d_frd: FloatArray | None = None    # (S, 3) nearest point per sector, body FRD; NaN rows empty
    image3d_m: FloatArray | None = None       # (el_bins, az_bins) range image
    image3d_quat: FloatArray | None = None    # (4,) attitude of the frame the image's rays were cast in


@dataclass(frozen=True, slots=True)
class _Sectors:
    """The 3-D grid's cells grouped by OBSTACLE_DISTANCE_3D sector: the cells (row-major indices) in sector
    order, each sector's first place and size in it, the sector of each place, and each cell's direction's
    cosines and sines (math's, as the per-sector loop this replaces computed them)."""

    order: NDArray[np.intp]
    starts: NDArray[np.intp]
    counts: NDArray[np.intp]
    sector_of: NDArray[np.intp]
    cos_el: FloatArray
    sin_el: FloatArray
    cos_az: FloatArray
    sin_az: FloatArray

    @classmethod
    def of(cls, c: SensorConfig, el: FloatArray, az: FloatArray) -> _Sectors:
        el_edges = np.linspace(0, c.scan3d_el_bins, c.scan3d_sectors_el + 1).astype(int)
        az_edges = np.linspace(0, c.scan3d_az_bins, c.scan3d_sectors_az + 1).astype(int)
        rows = np.searchsorted(el_edges, np.arange(c.scan3d_el_bins), side="right") - 1
        cols = np.searchsorted(az_edges, np.arange(c.scan3d_az_bins), side="right") - 1
        sector = (rows[:, None] * c.scan3d_sectors_az + cols[None, :]).ravel()
        order = np.argsort(sector, kind="stable")
        counts = np.bincount(sector, minlength=c.scan3d_sectors_el * c.scan3d_sectors_az)   # none empty (validate)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        trig = [np.array([f(v) for v in arr.ravel().tolist()]) for arr, f in
                ((el, math.cos), (el, math.sin), (az, math.cos), (az, math.sin))]
        return cls(order, starts, counts, sector[order], *trig)


@dataclass
class Sensors:
    cfg: SensorConfig
    physics: Physics | Body
    radius_m: float
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.cfg.validate()
        self.rng = np.random.default_rng(self.cfg.seed)
        n = self.cfg.scan_bins
        self.increment_deg = 360.0 / n
        ang = np.radians(np.arange(n) * self.increment_deg)
        self._scan_flu = np.stack([np.cos(ang), -np.sin(ang), np.zeros(n)], axis=1)   # FRD clockwise -> FLU
        c = self.cfg
        az = np.radians((np.arange(c.scan3d_az_bins) + 0.5) * 360.0 / c.scan3d_az_bins)
        el = np.radians(-90.0 + (np.arange(c.scan3d_el_bins) + 0.5) * 180.0 / c.scan3d_el_bins)
        e, a = np.meshgrid(el, az, indexing="ij")
        self._grid_flu = np.stack([np.cos(e) * np.cos(a), -np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
        # every ray of a scan goes out in one batch: scan bins, down, up and forward if fitted, the 3-D grid
        beams = [c.down_range_m] + [c.beam_range_m] * (int(c.up) + int(c.forward))
        grid = [c.scan3d_range_m] * (len(self._grid_flu) if c.scan3d else 0)
        self._max_m = np.array([c.scan_range_m] * n + beams + grid)[:, None]
        self._sectors = _Sectors.of(c, e, a)

    def _cast(self, origin: FloatArray, dirs_world: FloatArray, max_m: float | FloatArray) -> FloatArray:
        """Ranges along unit directions (K, 3) from just outside the vehicle; NaN beyond max, -1 dropped.

        max_m is one range or one per ray (K, 1).
        """
        near = self.physics.ray_starts(origin, dirs_world, self.radius_m + 0.01)     # (K,)
        far = np.broadcast_to(np.ravel(max_m), near.shape)
        out = cast(self.physics, origin, dirs_world, near, far, self.physics.extent_m < self.radius_m + 0.01)
        if self.cfg.noise_std_m > 0:
            out = out + self.rng.normal(0.0, self.cfg.noise_std_m, out.shape)
        if self.cfg.dropout > 0:
            out = np.where(self.rng.uniform(size=out.shape) < self.cfg.dropout, -1.0, out)
        return out

    def scan(self, st: RigidState) -> Scan:
        c = self.cfg
        rot = np.array(st.rows)                # quat_to_matrix of the state's quaternion, as read
        yaw = st.euler_rad[2]
        level = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1.0]])
        scan_rot = level if c.stabilised else rot
        n = c.scan_bins
        beams = [-rot[:, 2]] + ([rot[:, 2]] if c.up else []) + ([rot[:, 0]] if c.forward else [])
        grid = [self._grid_flu @ scan_rot.T] if c.scan3d else []
        ranges = self._cast(st.pos_m, np.concatenate([self._scan_flu @ scan_rot.T, beams, *grid]), self._max_m)
        scan = ranges[:n]
        down = float(ranges[n])
        up = float(ranges[n + 1]) if c.up else None
        fwd = float(ranges[n + 1 + int(c.up)]) if c.forward else None
        pts = img = None
        frame_q = None
        if c.scan3d:
            img = ranges[n + len(beams):].reshape(c.scan3d_el_bins, c.scan3d_az_bins)
            pts = self._sector_nearest(img)
            if c.stabilised:
                # cast level: OBSTACLE_DISTANCE_3D says body FRD, so turn the points into the tilted body frame,
                # and the range image carries the level frame's attitude
                to_body = rot.T @ level
                flip = np.array([1.0, -1.0, -1.0])
                pts = ((pts * flip) @ to_body.T) * flip
                frame_q = euler_to_quat(0.0, 0.0, yaw)
            else:
                frame_q = st.quat
        return Scan(st.t_s, scan, self.increment_deg, down, up, fwd, pts, img, frame_q)

    def _sector_nearest(self, img: FloatArray) -> FloatArray:
        """Nearest return per (elevation, azimuth) sector as body FRD points, (S, 3); NaN rows empty. Of equal
        nearest returns a sector's first in row-major order (np.nanargmin's), all sectors at once."""
        t = self._sectors
        vals = np.where(img > 0, img, np.inf).ravel()[t.order]          # grouped by sector, row-major within
        near = np.minimum.reduceat(vals, t.starts)                       # (S,)
        hit = np.flatnonzero(vals == np.repeat(near, t.counts))
        first = hit[np.r_[True, t.sector_of[hit[1:]] != t.sector_of[hit[:-1]]]]   # each sector's first nearest
        out = np.full((len(near), 3), np.nan)
        sec = np.flatnonzero(np.isfinite(near))                          # the sectors with a return
        cell, d = t.order[first[sec]], near[sec]
        out[sec] = np.stack([d * t.cos_el[cell] * t.cos_az[cell], d * t.cos_el[cell] * t.sin_az[cell],
                             -d * t.sin_el[cell]], axis=1)
        return out


def cast(physics: Physics | Body, origin: FloatArray, dirs_world: FloatArray, near: FloatArray, far: FloatArray,
         clear_of_body: bool) -> FloatArray:
    """Ranges (K,) along unit directions (K, 3) from `origin`, each ray from near[k] to far[k] (m); NaN: no hit.

    Only the rays that can hit anything are cast (hil_bridge.rays). clear_of_body: the rays start beyond the
    vehicle's own shape, so a ray that can reach nothing but the ground is worked out here with Bullet's own
    arithmetic; otherwise PyBullet may report the vehicle's own shape first, which reads as no hit, and every
    ray that can hit is cast.
    """
    start = origin + dirs_world * near[:, None]
    end = origin + dirs_world * far[:, None]
    if len(near) >= rays.MIN_RAYS:     # only the rays that can hit anything are cast (the rest: no hit)
        centres, radii, ground = physics.ray_targets()
        body, low = rays.reach(origin, dirs_world, near, far, centres, radii, ground)
        frac = np.ones(len(near))
        if clear_of_body:
            only_ground = np.flatnonzero(low & ~body)       # nothing but the ground can stop these
            frac[only_ground] = rays.ground_fractions(start[only_ground], end[only_ground])
        else:
            body = body | low
        hit = np.flatnonzero(body)
        if len(hit):
            frac[hit] = physics.ray_test(start[hit], end[hit])
    else:
        frac = physics.ray_test(start, end)
    out: FloatArray = np.where(frac < 1.0, near + frac * (far - near), np.nan)
    return out
