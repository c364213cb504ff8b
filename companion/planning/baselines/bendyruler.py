"""`bendyruler`: ArduPilot's BendyRuler horizontal search, written from its published description.

Each tick it probes bearings around the goal bearing, 5 degrees apart, up to 170 degrees either side
(nearest to the goal bearing first, left before right). A probe is the segment from the vehicle
OA_BR_LOOKAHEAD ahead (no further than 2 m past the goal); its margin is the smallest distance from the
segment to an obstacle's edge. The first probe whose margin exceeds OA_MARGIN_MAX and from whose end
one of three onward segments (towards the goal, and 45 degrees either side of it) also clears
OA_MARGIN_MAX wins. Hysteresis (OA_BR_CONT_ANGLE, OA_BR_CONT_RATIO): while avoiding, a new bearing
more than CONT_ANGLE from the previous one is taken only if its margin is at least CONT_RATIO times
the margin along the previous bearing. If no probe passes both steps: among the probes that pass the
first, the one nearest the current ground course; if none does, the one with the largest margin
(and the vehicle stops when even that margin is below -lookahead).

Differences from the autopilot, because a planner here is a pure function of its inputs: ArduPilot
shrinks its lookahead to half after failed searches and regrows it, and keeps its bearing memory across
ticks that did not search successfully; here the lookahead is fixed and the memory is the previous
setpoint's direction (`prev.dir`; none after arriving). As in ArduPilot, a tick whose straight path
was clear still leaves its bearing (the goal's) as the memory; only the hysteresis test itself is
skipped on such a tick.
Obstacles are the bounding cylinders whose height, grown by OA_MARGIN_MAX, spans the vehicle's altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from companion.core.fields import Checked, bounded
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.planning.baselines import params as baseline_params
from companion.planning.baselines.geometry import (
    arrived,
    check_inputs,
    in_band,
    planar_setpoint,
    segment_margins,
    wrap_pi,
)
from companion.planning.params import APFParams, ParamError

NAME = "bendyruler"
BEARING_STEP_DEG = 5.0          # ArduPilot probes every 5 degrees
MAX_DEVIATION_DEG = 170.0       # ... up to 170 degrees either side of the goal bearing
STEP2_MIN_M = 2.0               # the onward probe is at least this long (less only when the goal is nearer)
PAST_GOAL_M = 2.0               # the first probe may reach this far past the goal
STEP2_BEARINGS_DEG = (0.0, -45.0, 45.0)
LOW_SPEED_MPS = 0.2             # below this ground speed the heading stands in for the ground course


@dataclass(frozen=True, slots=True)
class BendyRulerParams(Checked):
    """ArduPilot's names and shipped defaults (AP_OABendyRuler, AP_OAPathPlanner); speed and r are ours.

    lookahead_m: OA_BR_LOOKAHEAD. margin_max_m: OA_MARGIN_MAX, the clearance a probe must keep from
    an obstacle's edge. cont_ratio / cont_angle_deg: OA_BR_CONT_RATIO / OA_BR_CONT_ANGLE (hysteresis;
    ratio 0 switches it off). speed_mps: cruise speed along the chosen bearing (as APFParams.speed).
    r_m: distance of the position setpoint ahead along it (as APFParams.r).
    """

    PREFIX = f"planner {NAME}: parameter "
    ERROR = ParamError

    lookahead_m: float = bounded(15.0, 1, 100, name="OA_BR_LOOKAHEAD")
    margin_max_m: float = bounded(5.0, 0, 100, name="OA_MARGIN_MAX")
    cont_ratio: float = bounded(1.5, 0, 10, name="OA_BR_CONT_RATIO")
    cont_angle_deg: float = bounded(75.0, 0, 180, name="OA_BR_CONT_ANGLE")
    speed_mps: float = bounded(APFParams().speed_mps, 0, 50, lo_open=True, name="speed")
    r_m: float = bounded(APFParams().r_m, 0, 100, lo_open=True, name="r")

    def as_dict(self) -> dict[str, float]:
        return baseline_params.as_dict(self)


def _deltas() -> FloatArray:
    """Bearing offsets from the goal bearing in search order: 0, +5, -5, +10, ... (rad, ENU: + is left)."""
    k = np.arange(1, int(MAX_DEVIATION_DEG / BEARING_STEP_DEG) + 1, dtype=np.float64) * BEARING_STEP_DEG
    out: FloatArray = np.radians(np.concatenate([[0.0], np.column_stack([k, -k]).reshape(-1)]))
    return out


@dataclass(frozen=True, slots=True)
class BendyRuler:
    """The planner: plain object, no I/O; the same inputs give the same setpoint."""

    params: BendyRulerParams = field(default_factory=BendyRulerParams)
    _deltas: FloatArray = field(init=False, repr=False, compare=False)
    _step2: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.params.validate()
        object.__setattr__(self, "_deltas", _deltas())
        object.__setattr__(self, "_step2", np.radians(np.array(STEP2_BEARINGS_DEG)))

    @classmethod
    def build(cls, preset: str | None = None, overrides: dict[str, float] | None = None) -> BendyRuler:
        """From ArduPilot's defaults, an optional preset (baselines/presets.toml) and NAME=VALUE overrides on top."""
        values = {**(baseline_params.preset(NAME, preset) if preset else {}), **(overrides or {})}
        return cls(baseline_params.with_overrides(BendyRulerParams(), values, NAME))

    @property
    def name(self) -> str:
        return NAME

    def probes(self, pos_m: FloatArray, goal_m: FloatArray, centres: FloatArray, radii: FloatArray
               ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Bearings (B,) in search order, first-step margins (B,), onward margins (B, 3), first-step length.

        pos_m, goal_m (2,) horizontal; centres (N, 2) and radii (N,) the obstacles seen.
        """
        p = self.params
        to_goal = goal_m - pos_m
        dist = math.hypot(*to_goal.tolist())
        step1 = min(p.lookahead_m, dist + PAST_GOAL_M)
        bearings = wrap_pi(math.atan2(to_goal[1], to_goal[0]) + self._deltas)                  # (B,)
        unit = np.column_stack([np.cos(bearings), np.sin(bearings)])                          # (B, 2)
        ends = pos_m + step1 * unit                                                           # (B, 2)
        m1 = segment_margins(np.broadcast_to(pos_m, ends.shape), ends, centres, radii)       # (B,)
        onward = goal_m - ends                                                                # (B, 2)
        dist2 = np.hypot(onward[:, 0], onward[:, 1])
        # ArduPilot's constrain(lookahead, 2 m, distance left): the low bound is tested first
        len2 = np.full_like(dist2, STEP2_MIN_M) if p.lookahead_m < STEP2_MIN_M else np.minimum(p.lookahead_m, dist2)
        b2 = np.arctan2(onward[:, 1], onward[:, 0])[:, None] + self._step2                   # (B, 3)
        ends2 = ends[:, None, :] + len2[:, None, None] * np.stack([np.cos(b2), np.sin(b2)], axis=-1)
        m2 = segment_margins(np.broadcast_to(ends[:, None, :], ends2.shape), ends2, centres, radii)   # (B, 3)
        return bearings, m1, m2, step1

    def plan(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
             prev: Setpoint | None = None) -> Setpoint:
        """Choose a bearing; PlannerInputError on misshapen or non-finite input."""
        goal = check_inputs(state, obstacles, goal_m)
        p = self.params
        pos = state.pos_m
        if math.hypot(goal[0] - pos[0], goal[1] - pos[1]) <= p.r_m:
            return arrived(pos, goal)
        centres, radii = in_band(obstacles, float(pos[2]), p.margin_max_m)
        here, there = pos[:2].copy(), goal[:2].copy()
        bearings, m1, m2, step1 = self.probes(here, there, centres, radii)
        ok1 = m1 > p.margin_max_m
        ok2 = m2 > p.margin_max_m
        passed = ok1 & ok2.any(axis=1)
        speed = p.speed_mps
        if passed.any():
            k = int(passed.argmax())
            active = k != 0 or int(ok2[k].argmax()) != 0
            bearing = float(bearings[k])
            if active and prev is not None and not prev.arrived and p.cont_ratio > 0:
                bearing = self._resist(here, bearing, float(m1[k]), prev, step1, centres, radii)
            return planar_setpoint(pos, goal, bearing, speed, p.r_m, k if active else -1)
        if ok1.any():                 # no two-step path: the first-step pass nearest the ground course
            vx, vy = float(state.vel_mps[0]), float(state.vel_mps[1])
            course = math.atan2(vy, vx) if vx * vx + vy * vy >= LOW_SPEED_MPS ** 2 else state.yaw_rad
            cands = np.flatnonzero(ok1)
            k = int(cands[np.abs(wrap_pi(course - bearings[cands])).argmin()])
        else:                         # nothing clears the margin: the largest margin, shortened when negative
            k = int(m1.argmax())
            if step1 + min(float(m1[k]), 0.0) <= 0.0:
                speed = 0.0
        sp = planar_setpoint(pos, goal, float(bearings[k]), speed, p.r_m if speed > 0 else 0.0, k)
        return sp if speed > 0 else replace(sp, speed_cap_mps=0.0)      # cruise stops too

    def _resist(self, here: FloatArray, bearing: float, margin: float, prev: Setpoint, step1: float,
                centres: FloatArray, radii: FloatArray) -> float:
        """ArduPilot's hysteresis: keep the previous bearing unless the new one is much better or near it."""
        px, py = float(prev.dir[0]), float(prev.dir[1])
        if not (math.isfinite(px) and math.isfinite(py)) or px * px + py * py < 1e-12:
            return bearing
        before = math.atan2(py, px)
        if abs(float(wrap_pi(before - bearing))) <= math.radians(self.params.cont_angle_deg):
            return bearing
        end = here + step1 * np.array([math.cos(before), math.sin(before)])
        m_before = float(segment_margins(here, end, centres, radii))
        return before if margin < self.params.cont_ratio * m_before else bearing
