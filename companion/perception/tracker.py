"""Points -> obstacles (clusters with radii) -> tracks with velocity estimates and a short memory.

Clustering: points taken in scan order are split where successive points are more than `gap_m`
apart, and long clusters (walls) are cut into pieces no wider than `max_width_m`, so each obstacle
is a compact circle as the collision cone assumes. Tracking: each new obstacle is matched to the
nearest live track within a gate; a matched track's velocity is low-pass filtered from its
displacement; tracks not seen for `memory_s` are dropped (until then the planner still avoids them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray, Obstacles


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    gap_m: float = 0.3
    max_width_m: float = 0.8
    min_radius_m: float = 0.05
    gate_m: float = 0.6
    velocity_alpha: float = 0.2
    still_mps: float = 0.15           # estimates below this are noise from re-clustering: the obstacle is still
    memory_s: float = 1.0
    half_height_m: float = 1.5        # a horizontal scan says nothing of height: assume it spans the flight level
    ground_clear_m: float = 0.15      # points this close to the ground are the ground
    improved_cone: bool = False       # build each obstacle's cone from its points (Alsaab and Bicker)
    vehicle_radius_m: float = 0.2     # points are grown by this for the improved cone
    max_tracks: int = 256             # bounded whatever arrives: the least recently seen go first

    def validate(self) -> TrackerConfig:
        for name in ("gap_m", "max_width_m", "min_radius_m", "gate_m", "memory_s", "half_height_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"perception.{name}={v!r} must be > 0")
        if not 0 < self.velocity_alpha <= 1:
            raise ValueError(f"perception.velocity_alpha={self.velocity_alpha!r} must be in (0, 1]")
        if not 1 <= self.max_tracks <= 100_000:
            raise ValueError(f"perception.max_tracks={self.max_tracks!r} must be in [1, 100000]")
        for name in ("still_mps", "ground_clear_m", "vehicle_radius_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 <= v <= 10):
                raise ValueError(f"perception.{name}={v!r} must be a finite number in [0, 10]")
        return self


Runs = tuple[NDArray[np.intp], NDArray[np.intp]]


def cluster_runs(points: FloatArray, cfg: TrackerConfig) -> Runs:
    """(starts, owner): the first index of each cluster's contiguous run, and each point's cluster."""
    k = len(points)
    d = points[1:] - points[:-1]
    step = np.zeros(k)
    step[1:] = np.sqrt(np.add.reduce(d * d, axis=1))          # |p_i - p_(i-1)|, as np.linalg.norm sums it
    new_group = step > cfg.gap_m
    along = np.where(new_group, 0.0, step).cumsum()
    # `along` at each point's group start: it never decreases, so the running maximum over the starts
    base = np.maximum.accumulate(np.where(new_group, along, 0.0))
    piece = np.floor((along - base) / cfg.max_width_m)
    boundary = np.ones(k, dtype=bool)
    boundary[1:] = new_group[1:] | (piece[1:] != piece[:-1])
    owner: NDArray[np.intp] = boundary.cumsum() - 1
    return boundary.nonzero()[0], owner


def improved_cones(points: FloatArray, starts: NDArray[np.intp], origin: FloatArray, grow_m: float,
                   owner: NDArray[np.intp] | None = None) -> tuple[FloatArray, FloatArray]:
    """Alsaab and Bicker's cone per cluster (thesis, "Addition of Collision Cone"): every point grown by
    the vehicle radius, the outermost left and right tangents seen from origin. Returns the cone's
    axis angle and half-angle per cluster (ENU, radians). Vectorised with reduceat over the runs;
    owner (K,), each point's run, as cluster_runs gives it (found from starts when not given)."""
    rel = points[:, :2] - origin[:2]
    d = np.hypot(rel[:, 0], rel[:, 1])
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    # unwrap each run around its first point so that left/right compare across +-pi
    if owner is None:
        owner = np.cumsum(np.isin(np.arange(len(points)), starts)) - 1
    ref = phi[starts][owner]
    phi = ref + np.remainder(phi - ref + np.pi, 2 * np.pi) - np.pi
    half = np.arcsin(np.minimum(grow_m / np.maximum(d, 1e-9), 1.0))
    left = np.maximum.reduceat(phi + half, starts)
    right = np.minimum.reduceat(phi - half, starts)
    return 0.5 * (left + right), 0.5 * (left - right)


def _reach(points: FloatArray, centre: FloatArray, owner: NDArray[np.intp], foot: FloatArray | None) -> FloatArray:
    """Each point's distance (K,) from its cluster's centre, plus its footprint (np.linalg.norm's sum)."""
    rel = points - centre[owner]
    reach: FloatArray = np.sqrt(np.add.reduce(rel * rel, axis=1))
    return reach if foot is None else reach + foot


def cluster(points: FloatArray, cfg: TrackerConfig, origin: FloatArray | None = None,
            footprint_m: FloatArray | None = None, runs: Runs | None = None) -> tuple[FloatArray, FloatArray]:
    """Centres (M, 3) and radii (M,) of the obstacles in one ordered scan of points (K, 3). Vectorised.

    Successive points more than gap_m apart start a new obstacle, and a long run (a wall) is cut
    every max_width_m of its length, so each obstacle is a compact circle as the cone assumes.
    A sensor sees only an obstacle's near side: with the sensor's origin given, each centre is set
    one radius (at most half max_width_m) behind the visible surface, and the radius grown so that the
    circle still holds every point. footprint_m (K,) is each
    return's half-width (range x tan(half a bin)): a far obstacle hit by one beam is that wide.
    runs: cluster_runs(points, cfg), where the caller has it already.
    """
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    starts, owner = cluster_runs(points, cfg) if runs is None else runs
    centre = 0.5 * (np.minimum.reduceat(points, starts, axis=0) + np.maximum.reduceat(points, starts, axis=0))
    radius = np.maximum(np.maximum.reduceat(_reach(points, centre, owner, footprint_m), starts), cfg.min_radius_m)
    if origin is not None:
        away = centre[:, :2] - origin[:2]
        n = np.hypot(away[:, 0], away[:, 1])
        ok = n > 1e-6
        push = np.minimum(radius, cfg.max_width_m / 2)
        if np.count_nonzero(ok) == len(ok):
            centre[:, :2] += away * (push / n)[:, None]
        else:
            centre[ok, :2] += away[ok] * (push[ok] / n[ok])[:, None]
        # the circle must still hold every point seen: a flat piece (a wall) whose circle only touched the
        # surface at its middle would leave a notch as deep as the push where two pieces meet
        radius = np.maximum(np.maximum.reduceat(_reach(points, centre, owner, footprint_m), starts),
                            cfg.min_radius_m)
    return centre, radius


# Tracker.obstacles' time-independent parts: velocity, radius, half-height, level-scan mask, cone axis and half-angle
_Fixed = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray]


@dataclass
class Tracker:
    cfg: TrackerConfig = field(default_factory=TrackerConfig)
    pos: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    vel: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: FloatArray = field(default_factory=lambda: np.zeros(0))
    seen_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    half_height: FloatArray = field(default_factory=lambda: np.zeros(0))   # NaN: from a flat scan
    cone_axis: FloatArray = field(default_factory=lambda: np.zeros(0))     # NaN: no improved cone
    cone_half: FloatArray = field(default_factory=lambda: np.zeros(0))
    # what obstacles() gives that does not change with time, kept from one scan to the next (_fixed)
    _fixed: _Fixed | None = field(default=None, init=False, repr=False, compare=False)

    def update(self, centres: FloatArray, radii: FloatArray, t_s: float,
               half_heights: FloatArray | None = None, cones: tuple[FloatArray, FloatArray] | None = None) -> None:
        """Fold one scan's obstacles into the tracks; vectorised over clusters x tracks.

        Each new obstacle takes its nearest track (predicted to t_s) within the gate; where several
        want one track, the nearest wins and the others start tracks of their own. half_heights (M,)
        come from 3-D sensing; without them (a horizontal scan) an obstacle is taken to span the
        flight level (cfg.half_height_m about the vehicle's altitude).
        """
        cfg = self.cfg
        self._fixed = None                  # the tracks change now
        m, n = len(centres), len(self.pos)
        hh_new = None if half_heights is None else np.asarray(half_heights, dtype=np.float64)
        match = self._match(centres, radii, t_s) if n and m else np.full(m, -1)
        hit = match >= 0
        n_hit = int(np.count_nonzero(hit))
        j = match if n_hit == m else match[hit]
        if n_hit:
            got, r_got = (centres, radii) if n_hit == m else (centres[hit], radii[hit])
            vel_j = self.vel[j]
            dt = (t_s - self.seen_s[j])[:, None]
            v = np.where(dt > 1e-6, (got - self.pos[j]) / np.maximum(dt, 1e-6), vel_j)
            vel_j = (1 - cfg.velocity_alpha) * vel_j + cfg.velocity_alpha * v
            # wider than any one mover: structure (a wall seen in part), whose centre moves with the view
            vel_j[r_got > cfg.max_width_m] = 0.0
            self.vel[j], self.pos[j], self.radius[j], self.seen_s[j] = vel_j, got, r_got, t_s
            self.half_height[j] = np.nan if hh_new is None else hh_new[hit]
        # a cone holds for the scan it came from: tracks not refreshed now fall back to their circle
        if cones is None:
            self.cone_axis.fill(np.nan)
            self.cone_half.fill(np.nan)
        else:
            if j.size < n:
                stale = np.ones(n, dtype=bool)
                stale[j] = False
                self.cone_axis[stale] = np.nan
                self.cone_half[stale] = np.nan
            self.cone_axis[j], self.cone_half[j] = cones[0][hit], cones[1][hit]
        keep = (t_s - self.seen_s) <= cfg.memory_s
        if n_hit == m and n <= cfg.max_tracks and np.count_nonzero(keep) == n:   # no new track, none dropped
            return
        new = ~hit
        fresh = m - n_hit
        unknown = np.full(fresh, np.nan)
        self.pos = np.concatenate([self.pos[keep], centres[new]])
        self.vel = np.concatenate([self.vel[keep], np.zeros((fresh, 3))])
        self.radius = np.concatenate([self.radius[keep], radii[new]])
        self.seen_s = np.concatenate([self.seen_s[keep], np.full(fresh, t_s)])
        self.half_height = np.concatenate([self.half_height[keep], unknown if hh_new is None else hh_new[new]])
        self.cone_axis = np.concatenate([self.cone_axis[keep], unknown if cones is None else cones[0][new]])
        self.cone_half = np.concatenate([self.cone_half[keep], unknown if cones is None else cones[1][new]])
        if len(self.seen_s) > cfg.max_tracks:      # a flood of clusters: keep the most recently seen
            last = np.argsort(self.seen_s, kind="stable")[-cfg.max_tracks:]
            for name in ("pos", "vel", "radius", "seen_s", "half_height", "cone_axis", "cone_half"):
                setattr(self, name, getattr(self, name)[last])

    def _match(self, centres: FloatArray, radii: FloatArray, t_s: float) -> NDArray[np.intp]:
        """Each new obstacle's track (M,), -1 for none: the nearest (predicted to t_s) within the gate;
        where several want one track, the nearest claimant (the first of equals) keeps it."""
        pred = self.pos + self.vel * (t_s - self.seen_s)[:, None]
        d = centres[:, None, :2] - pred[None, :, :2]
        dist = np.sqrt((d * d).sum(axis=2))                                    # (M, N) horizontal
        best = dist.argmin(axis=1)
        best_d = dist.min(axis=1)
        ok = best_d <= self.cfg.gate_m + radii
        if len(set(best.tolist())) < len(best):        # a track claimed twice
            order = np.lexsort((best_d, best))
            claimed = best[order]
            first = np.ones(len(best), dtype=bool)
            first[1:] = claimed[1:] != claimed[:-1]
            winner = np.zeros(len(best), dtype=bool)
            winner[order[first]] = True
            ok &= winner
        match: NDArray[np.intp] = np.where(ok, best, -1)
        return match

    def _fixed_parts(self) -> _Fixed:
        """Every track's velocity (still ones zeroed), radius, half-height (a level scan's: the configured
        one), flat-scan mask and cone, as obstacles() gives them: they change only with a scan, and a tick
        comes two or three times a scan, so they are made once per scan, read-only (every tick's obstacles
        share them; nothing downstream writes to its input)."""
        if self._fixed is None:
            vel = self.vel.copy()
            vel[np.sqrt(np.add.reduce(vel * vel, axis=1)) < self.cfg.still_mps] = 0.0   # (np.linalg.norm's sum)
            flat = np.isnan(self.half_height)
            hh = self.half_height.copy()
            hh[flat] = self.cfg.half_height_m
            parts: _Fixed = (vel, self.radius.copy(), hh, flat, self.cone_axis.copy(), self.cone_half.copy())
            for a in parts:
                a.flags.writeable = False
            self._fixed = parts
        return self._fixed

    def obstacles(self, t_s: float, flight_z_m: float) -> Obstacles:
        """Live tracks as planner obstacles, positions extrapolated to t_s (memory included)."""
        age = t_s - self.seen_s
        keep = age <= self.cfg.memory_s
        vel, radius, hh, flat, axis, half = self._fixed_parts()
        pos = self.pos
        if np.count_nonzero(keep) != len(keep):     # some tracks past their memory
            pos, vel, radius, hh, flat = pos[keep], vel[keep], radius[keep], hh[keep], flat[keep]
            axis, half, age = axis[keep], half[keep], age[keep]
        pos = pos + vel * age[:, None]
        if np.count_nonzero(flat) == len(flat):     # every track from a level scan
            pos[:, 2] = flight_z_m
        else:
            pos[flat, 2] = flight_z_m
        cones = (axis, half) if self.cfg.improved_cone else (None, None)
        return Obstacles(pos, vel, radius, hh, *cones)


_NEIGHBOURS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                        if (dx, dy, dz) > (0, 0, 0)], dtype=np.int64)     # 13: each adjacent pair once


def _components(keys: np.ndarray) -> np.ndarray:
    """Connected-component label (M,) of integer voxel keys (M, 3) under 26-adjacency (vectorised)."""
    m = len(keys)
    lo = keys.min(axis=0) - 1
    span = keys.max(axis=0) - lo + 2
    mult = np.array([span[1] * span[2], span[2], 1])
    code = ((keys - lo) * mult).sum(axis=1)
    order = np.argsort(code)
    sorted_code = code[order]
    # the code is linear in the key, so a neighbour's is the voxel's plus the offset's: all 13 looked up at once,
    # (13, M), offsets in rows (the pairs in the order one lookup per offset gives)
    c = code[None, :] + (_NEIGHBOURS @ mult)[:, None]
    j = np.searchsorted(sorted_code, c)
    hit = (j < m) & (sorted_code[np.minimum(j, m - 1)] == c)
    a, b = np.nonzero(hit)[1], order[j[hit]]
    label = np.arange(m)
    while True:                                      # min-label propagation with pointer jumping
        new = label.copy()
        np.minimum.at(new, a, label[b])
        np.minimum.at(new, b, label[a])
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new


def unique_rows(rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.intp]]:
    """np.unique(rows, axis=0, return_inverse=True) for integer rows (M, D): the distinct rows in lexicographic
    order and each row's place among them. Each row is coded as one integer ordered as the rows are (offsets
    from the column minima, mixed radix), so numpy sorts M integers instead of M structured records (5x faster
    for a scan's 1300 points)."""
    lo, hi = rows.min(axis=0), rows.max(axis=0)
    if float(np.prod(hi.astype(np.float64) - lo.astype(np.float64) + 1.0)) >= 2.0 ** 62:   # no room for the code
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        return uniq, inv.reshape(-1)
    span = hi - lo + 1
    weight = np.ones(rows.shape[1], dtype=np.int64)
    weight[:-1] = np.cumprod(span[:0:-1])[::-1]
    _, first, inv = np.unique((rows - lo) @ weight, return_index=True, return_inverse=True)
    return rows[first], inv.reshape(-1)


def voxel_cluster(points: FloatArray, voxel_m: float, max_width_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """3-D points (K, 3) grouped into obstacles: voxels of voxel_m joined where they touch (26-adjacency),
    each object then cut into pieces no wider than max_width_m in x and y.

    Returns bounding cylinders per piece: centres (M, 3), radii (M,), half-heights (M,). Joining first keeps
    one surface from being hundreds of voxels; cutting it (from the object's own corner, on a grid of
    max_width_m) keeps each obstacle compact, as the planar scan's walls are (`cluster`): one cylinder
    round a whole wall would cover what lies just behind it, a goal included.
    """
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    keys = np.floor(points / voxel_m).astype(np.int64)
    uniq, inv = unique_rows(keys)
    comp = _components(uniq)
    _, comp = np.unique(comp, return_inverse=True)
    obj = comp[inv]
    corner = np.full((int(obj.max()) + 1, 2), np.inf)
    np.minimum.at(corner, obj, points[:, :2])
    cell = np.floor((points[:, :2] - corner[obj]) / max_width_m).astype(np.int64)
    _, piece = unique_rows(np.column_stack([obj, cell]))
    m = int(piece.max()) + 1
    lo = np.full((m, 3), np.inf)
    hi = np.full((m, 3), -np.inf)
    np.minimum.at(lo, piece, points)
    np.maximum.at(hi, piece, points)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) + voxel_m * 0.25
    return centre, np.hypot(half[:, 0], half[:, 1]), half[:, 2]
