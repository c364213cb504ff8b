"""Obstacles (clusters with radii: companion.perception.clusters) -> tracks with velocity estimates and a
short memory; TrackerConfig, the configuration of both.

Tracking: each new obstacle is matched to the nearest live track within a gate; a matched track's velocity
is low-pass filtered from its displacement; tracks not seen for `memory_s` are dropped (until then the
planner still avoids them).

A tracker can neither invent an obstacle nor lose one through its own arithmetic:

- Frames: readings that arrive together (a burst of proximity sectors a millisecond apart) are one
  frame, however many messages bring it: an update that names the frame of the update before it
  replaces that update (`update(frame=...)`), so the frame is folded in once.
- Velocity: a displacement says something of velocity only over `min_velocity_dt_s` or more (each
  track keeps the observation its velocity was last measured from), and no estimate is faster than
  `max_obstacle_speed_mps`: two readings a millisecond apart would make tracks of 1000 m/s,
  extrapolated hundreds of metres away while the obstacle stood still.
- Extent: seen from near, or reaching into the scan's minimum range, an obstacle shows only part of
  itself and looks smaller than it is (`Sighting`, companion.perception.sighting). The radius it was last
  seen whole with (from far enough, clear of the minimum range, with enough beams on it), less its beams'
  footprint, is its credible extent, kept (fading over EXTENT_HOLD_S) while the views are partial and
  smaller, instead of shrinking to a sliver.
- Structure: a piece cut from a wall is still (`clusters.wall_pieces`): where the cut falls moves with the
  view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core.fields import Checked, bounded
from companion.core.state import FloatArray, Obstacles
from companion.perception.depth import DepthInputConfig
from companion.perception.sighting import Sighting

# Readings from one source within this of a frame's first are that frame (companion.service.inbox.Bursts):
# ArduPilot's eight proximity sectors come back to back about 1 ms apart, at 10 Hz, so a frame never spans
# two of its bursts; below min_velocity_dt_s, so no velocity is ever measured within one frame.
BURST_S = 0.02
# A scan's view with fewer returns on an obstacle is no measure of its extent (one or two beams show their
# own footprint, an upper bound on its width): it updates the track as seen but sets no credible extent.
WHOLE_BEAMS = 3
# A view whose nearest return is fewer than this many credible radii away sees the obstacle only in part
# (from two radii, a circle shows about 94% of its width; nearer, its flanks turn away from the sensor and
# the view narrows to its front).
WHOLE_RADII = 2.0
# A credible extent fades toward the partial views over this time constant: long enough to carry it through
# a final approach and a hover beside the obstacle, short enough that an extent carried to the wrong object
# (two obstacles that were one cluster from afar) fades within seconds.
EXTENT_HOLD_S = 3.0


@dataclass(frozen=True, slots=True)
class TrackerConfig(Checked):
    WHERE = "perception"

    gap_m: float = bounded(0.3, 0, 1e6, unit="m", lo_open=True)
    max_width_m: float = bounded(0.8, 0, 1e6, unit="m", lo_open=True)
    min_radius_m: float = bounded(0.05, 0, 1e6, unit="m", lo_open=True)
    gate_m: float = bounded(0.6, 0, 1e6, unit="m", lo_open=True)
    velocity_alpha: float = bounded(0.2, 0, 1, lo_open=True)
    # estimates below this are noise from re-clustering: the obstacle is still
    still_mps: float = bounded(0.15, 0, 10, unit="m/s")
    memory_s: float = bounded(1.0, 0, 1e6, unit="s", lo_open=True)
    # a horizontal scan says nothing of height: assume it spans the flight level
    half_height_m: float = bounded(1.5, 0, 1e6, unit="m", lo_open=True)
    ground_clear_m: float = bounded(0.15, 0, 10, unit="m")  # points this close to the ground are the ground
    # ... and, for a depth camera's points, this much more per metre of horizontal distance from the camera: a
    # degree of attitude error, or stereo's depth noise at a grazing angle, lifts flat ground 10 m away by
    # decimetres
    ground_rise_per_m: float = bounded(0.035, 0, 1)
    improved_cone: bool = False       # build each obstacle's cone from its points (Alsaab and Bicker)
    vehicle_radius_m: float = bounded(0.2, 0, 10, unit="m")  # points are grown by this for the improved cone
    max_tracks: int = bounded(256, 1, 100_000)  # bounded whatever arrives: the least recently seen go first
    # observations closer in time say nothing of velocity (a burst's readings are 1 ms apart); under a
    # 20 Hz scan's 50 ms, so each scan still measures, and a faster stream measures over several frames
    min_velocity_dt_s: float = bounded(0.04, BURST_S, 10, unit="s", lo_open=True)   # above a burst's span
    # faster than what moves near a small multirotor: a clustering artefact
    max_obstacle_speed_mps: float = bounded(3.0, 0, 100, unit="m/s", lo_open=True)
    depth: DepthInputConfig = field(default_factory=DepthInputConfig)     # [perception.depth]


# Tracker.obstacles' time-independent parts: velocity, radius, half-height, level-scan mask, cone axis and half-angle
_Fixed = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray]
# every per-track array of a Tracker, in one place: new tracks, the max_tracks cut and a frame's undo use it
_TRACK_FIELDS = ("pos", "vel", "radius", "seen_s", "half_height", "cone_axis", "cone_half", "ref_pos", "ref_s",
                 "extent", "extent_s")


def _clip_speed(vel: FloatArray, top_mps: float) -> FloatArray:
    """vel (N, 3) with every row faster than top_mps scaled down to it (in place; returned)."""
    speed = np.sqrt(np.add.reduce(vel * vel, axis=1))
    over = speed > top_mps
    if over.any():
        vel[over] *= (top_mps / speed[over])[:, None]
    return vel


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
    # the observation each track's velocity was last measured from (min_velocity_dt_s)
    ref_pos: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    ref_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    # each track's credible extent (the radius it was last seen whole with; 0: never) and when
    extent: FloatArray = field(default_factory=lambda: np.zeros(0))
    extent_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    # what obstacles() gives that does not change with time, kept from one scan to the next (_fixed)
    _fixed: _Fixed | None = field(default=None, init=False, repr=False, compare=False)
    # the open frame (update's frame) and the tracks as they were before its first update
    _frame: int | None = field(default=None, init=False, repr=False, compare=False)
    _undo: dict[str, FloatArray] | None = field(default=None, init=False, repr=False, compare=False)

    def _open(self, frame: int | None) -> None:
        """Before an update: a frame that grew goes back to the tracks before it; a new one keeps them."""
        if frame is not None and frame == self._frame and self._undo is not None:
            for name, a in self._undo.items():
                setattr(self, name, a.copy())
        elif frame is not None:
            self._undo = {name: getattr(self, name).copy() for name in _TRACK_FIELDS}
        else:
            self._undo = None
        self._frame = frame

    def update(self, centres: FloatArray, radii: FloatArray, t_s: float,
               half_heights: FloatArray | None = None, cones: tuple[FloatArray, FloatArray] | None = None,
               seen: Sighting | None = None, frame: int | None = None,
               structure: NDArray[np.bool_] | None = None) -> None:
        """Fold one scan's obstacles into the tracks; vectorised over clusters x tracks.

        Each new obstacle takes its nearest track (predicted to t_s) within the gate; where several
        want one track, the nearest wins and the others start tracks of their own. half_heights (M,)
        come from 3-D sensing; without them (a horizontal scan) an obstacle is taken to span the
        flight level (cfg.half_height_m about the vehicle's altitude).

        frame: an id for readings that come in several messages (a burst of sectors). An update with the
        frame of the update just before it is that frame again, grown: the tracks go back to what they
        were before the frame's first update and take this one instead, so a frame is folded in once.

        seen: how a scan saw these obstacles (Sighting). A view whose nearest return lies within
        WHOLE_RADII of the track's credible extent, or within twice that extent of the sensor's minimum
        range (the circle may reach where nothing is seen), shows only part of the obstacle: smaller than its
        credible extent, the track keeps that extent (fading toward the view over EXTENT_HOLD_S since it was
        last seen whole), where it was when the view overlaps it, else behind the view (_credible); either
        way the circle holds what the view holds. A partial view measures no velocity (the next view that is
        not partial measures it from the last that was). Only a view that is not partial, with WHOLE_BEAMS
        returns or more, sets the credible extent, its radius less its widest return's footprint (what the
        beams' width adds is no part of the obstacle; a near view, with narrow beams, would rightly be
        smaller): a far obstacle under one or two beams is as wide as their footprint, an upper bound, not a
        measure (such a view updates the track as seen). Without `seen` (sectors, 3-D points, range
        images) every view is whole.

        structure (M,): obstacles that are pieces of a wall (wall_pieces): still, whatever their centres did
        (the cut that made them moves with the view, so their centres slide along the wall as the vehicle
        flies by: measured, they would chase it).
        """
        cfg = self.cfg
        self._open(frame)
        self._fixed = None                  # the tracks change now
        m, n = len(centres), len(self.pos)
        hh_new = None if half_heights is None else np.asarray(half_heights, dtype=np.float64)
        match = self._match(centres, radii, t_s) if n and m else np.full(m, -1)
        hit = match >= 0
        n_hit = int(np.count_nonzero(hit))
        j = match if n_hit == m else match[hit]
        whole = np.ones(m, dtype=bool)      # seen whole: sets the credible extent
        part = np.zeros(m, dtype=bool)      # seen in part: the credible extent stands
        if seen is not None and m:
            known = np.zeros(m)             # the matched tracks' credible extents (new obstacles: none)
            known[hit] = self.extent[j]
            part = (seen.near_m < WHOLE_RADII * known) | (seen.near_m - seen.blind_m < 2.0 * known)
            whole = ~part & (seen.beams >= WHOLE_BEAMS)
        if n_hit:
            got, r_got = (centres, radii) if n_hit == m else (centres[hit], radii[hit])
            whole_j, part_j = (whole, part) if n_hit == m else (whole[hit], part[hit])
            if part_j.any():
                got, r_got = self._credible(j, got, r_got, part_j, t_s, seen.origin_m if seen else np.zeros(3))
            vel_j = self.vel[j]
            dt = t_s - self.ref_s[j]
            # a partial view's centre moves with the view, not the obstacle: it measures no velocity
            measured = (dt >= cfg.min_velocity_dt_s) & ~part_j
            if measured.all():              # every track measured (a scan's usual case): no masks
                v = (got - self.ref_pos[j]) / dt[:, None]
                vel_j = (1 - cfg.velocity_alpha) * vel_j + cfg.velocity_alpha * v
                self.ref_pos[j], self.ref_s[j] = got, t_s
            elif measured.any():
                v = (got - self.ref_pos[j]) / np.maximum(dt, cfg.min_velocity_dt_s)[:, None]
                vel_j = np.where(measured[:, None], (1 - cfg.velocity_alpha) * vel_j + cfg.velocity_alpha * v,
                                 vel_j)
                self.ref_pos[j] = np.where(measured[:, None], got, self.ref_pos[j])
                self.ref_s[j] = np.where(measured, t_s, self.ref_s[j])
            vel_j = _clip_speed(vel_j, cfg.max_obstacle_speed_mps)
            # wider than any one mover, or a piece cut from a wall: structure, whose centre moves with the view
            vel_j[r_got > cfg.max_width_m] = 0.0
            if structure is not None:
                vel_j[structure if n_hit == m else structure[hit]] = 0.0
            self.vel[j], self.pos[j], self.radius[j], self.seen_s[j] = vel_j, got, r_got, t_s
            self.half_height[j] = np.nan if hh_new is None else hh_new[hit]
            if seen is None:                # no Sighting: every view whole, its radius the extent
                self.extent[j], self.extent_s[j] = r_got, t_s
            elif whole_j.any():
                self.extent[j] = np.where(whole_j, self._extent(r_got, seen.foot_m[hit]), self.extent[j])
                self.extent_s[j] = np.where(whole_j, t_s, self.extent_s[j])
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
        now = np.full(fresh, t_s)
        add = {"pos": centres[new], "vel": np.zeros((fresh, 3)), "radius": radii[new], "seen_s": now,
               "half_height": unknown if hh_new is None else hh_new[new],
               "cone_axis": unknown if cones is None else cones[0][new],
               "cone_half": unknown if cones is None else cones[1][new],
               "ref_pos": centres[new], "ref_s": now,
               "extent": np.where(whole[new], radii[new] if seen is None else self._extent(radii[new],
                                                                                            seen.foot_m[new]), 0.0),
               "extent_s": now}
        for name in _TRACK_FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name)[keep], add[name]]))
        if len(self.seen_s) > cfg.max_tracks:      # a flood of clusters: keep the most recently seen
            last = np.argsort(self.seen_s, kind="stable")[-cfg.max_tracks:]
            for name in _TRACK_FIELDS:
                setattr(self, name, getattr(self, name)[last])

    def _extent(self, radii: FloatArray, foot_m: FloatArray) -> FloatArray:
        """The credible extent of whole views: their radii less their widest returns' footprints."""
        out: FloatArray = np.maximum(radii - foot_m, self.cfg.min_radius_m)
        return out

    def _credible(self, j: NDArray[np.intp], got: FloatArray, r_got: FloatArray, part: NDArray[np.bool_],
                  t_s: float, origin_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Matched obstacles' centres and radii, where a partial view (`part`) is smaller than its
        track's credible extent (faded toward the view over EXTENT_HOLD_S since the track was last seen
        whole): a view that overlaps the track's circle (at that extent) keeps the track where it is, its
        radius grown to hold the view too (a flank seen past the minimum range lies on the obstacle, the
        obstacle does not lie behind the flank); one that does not is given the extent behind itself, its
        centre moved back from origin_m by what its radius grew. Where it is, not where its velocity would
        carry it: a partial view measures no velocity, so one left from re-clustering would carry the
        circle off the obstacle for as long as the views stay partial."""
        ext = self.extent[j]
        fade = np.exp(-np.maximum(t_s - self.extent_s[j], 0.0) / EXTENT_HOLD_S)
        held = r_got + (ext - r_got) * fade
        shrunk = part & (held > r_got)
        if not shrunk.any():
            return got, r_got
        pred = self.pos[j, :2]
        off = got[:, :2] - pred
        apart = np.sqrt(np.add.reduce(off * off, axis=1))
        coast = shrunk & (apart <= held + r_got)
        back = shrunk & ~coast
        got = got.copy()
        radius = np.where(coast, np.maximum(held, apart + r_got), np.where(back, held, r_got))
        got[coast, :2] = pred[coast]
        if back.any():
            away = got[back, :2] - origin_m[:2]
            dist = np.sqrt(np.add.reduce(away * away, axis=1))
            grow = held[back] - r_got[back]
            got[back, :2] += away * np.where(dist > 1e-6, grow / np.maximum(dist, 1e-6), 0.0)[:, None]
        return got, radius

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
