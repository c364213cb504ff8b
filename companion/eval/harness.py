"""The fast closed-loop harness (`--sim kinematic`): planner -> autopilot -> reduced quadrotor, at 240 Hz.

Obstacles are moved every physics step, the planner sees them as bounding cylinders with their true
velocities (perfect knowledge, as in the thesis), and collisions come from the true geometry: the
vehicle's bounding sphere touching an obstacle's surface or the ground. Deterministic: the same
scenario, planner and parameters give the same trajectory to the bit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core.fields import Checked, Rule, bounded, one_of
from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.eval.metrics import Metrics, compute_metrics
from companion.guidance.guidance import RATES, Command, Failed, Guidance, GuidanceConfig
from companion.perception.tracker import TrackerConfig
from companion.planning.base import Planner, RatePlanner
from companion.planning.cruise import CRUISE, SETPOINT_MODES, CruiseConfig
from companion.planning.escape import EscapeConfig
from companion.vehicle.airframe import Airframe, load_airframe
from companion.vehicle.model import PositionController, QuadModel
from companion.world.scenario import Scenario
from companion.world.shapes import World

# what the emulated autopilot follows of a command in each mode: (position setpoint, velocity feed-forward)
_TRACK: dict[str, Callable[[Command], tuple[FloatArray | None, FloatArray | None]]] = {
    CRUISE: lambda c: (c.pos_m, c.vel_mps),
    "position": lambda c: (c.pos_m, None),
    "position+velocity": lambda c: (c.pos_m, c.vel_mps),
    "velocity": lambda c: (None, c.vel_mps),
}
assert tuple(_TRACK) == SETPOINT_MODES
_BATCH = 48  # physics steps per vectorised collision test
# told every planner tick (its time, the state, the obstacles given to guidance, what guidance returned, and the
# guidance itself, whose cruise, escape and guard may be read but not changed): to measure a flight from within
TickObserver = Callable[[float, VehicleState, Obstacles, Command | Failed, Guidance], None]


def contacts(world: World, pos: FloatArray, centres: FloatArray, radius: float) -> NDArray[np.bool_]:
    """Which of K positions (K, 3) put the vehicle's bounding sphere on an obstacle or the ground: (K,).

    centres: the obstacle centres, (N, 3) for all K, or (K, N, 3) one set per position."""
    touch: NDArray[np.bool_] = pos[:, 2] <= radius
    if len(world):
        touch |= world.surface_distance(pos, centres).min(axis=-1) <= radius
    return touch


def _first_contact(world: World, pos: FloatArray, centres: FloatArray, radius: float) -> int:
    """Index of the first sample where the vehicle's bounding sphere touches an obstacle or the ground."""
    idx = np.flatnonzero(contacts(world, pos, centres, radius))
    return int(idx[0]) if idx.size else -1


def obstacle_view(world: World, piece_m: float | None) -> Callable[[FloatArray, FloatArray], Obstacles]:
    """How the planner sees the world's obstacles: (centres (N, 3), velocities (N, 3)) -> Obstacles.

    A box longer than piece_m is its pieces (as the service's tracker cuts a sensed wall); None: one
    bounding cylinder per obstacle (the thesis's perfect knowledge)."""
    n_obs = len(world)
    if piece_m is not None:
        owner, offset, p_radius, p_hh = world.pieces(piece_m)
    else:
        owner, offset = np.arange(n_obs), np.zeros((n_obs, 3))
        p_radius, p_hh = world.bound_radius_m, world.bound_half_height_m

    def seen_as(centres_m: FloatArray, vel_mps: FloatArray) -> Obstacles:
        return Obstacles(centres_m[owner] + offset, vel_mps[owner], p_radius, p_hh)

    return seen_as


@dataclass(frozen=True, slots=True)
class HarnessConfig(Checked):
    WHERE = "harness"
    RULES = (Rule("planner_hz", lambda c: c.planner_hz <= c.physics_hz, "must be at most physics_hz={physics_hz:g}"),)

    physics_hz: float = bounded(240.0, 0, 1e5, unit="Hz", lo_open=True)
    planner_hz: float = bounded(240.0, 0, math.inf, unit="Hz", lo_open=True)
    setpoint_mode: str = one_of(CRUISE, SETPOINT_MODES)
    airframe: str = "ardrone2-indoor"
    # None: the scenario's own limit
    max_time_s: float | None = bounded(None, 0, math.inf, unit="s", lo_open=True, optional=True)
    # cruise mode; None: the airframe's
    cruise_speed_mps: float | None = bounded(None, 0, math.inf, unit="m/s", lo_open=True, optional=True)
    escape: EscapeConfig = field(default_factory=EscapeConfig)    # cruise mode: virtual obstacles where progress stalls
    cruise: CruiseConfig = field(default_factory=CruiseConfig)    # the cruise's physics and the guard's response
    guard: bool = True              # the clearance guard (off only to fly the thesis's method alone)
    # the planner sees a box longer than this as pieces (as the service's tracker cuts a sensed wall); None:
    # one bounding cylinder per obstacle, the thesis's perfect knowledge
    piece_m: float | None = TrackerConfig().max_width_m

    def guidance(self) -> GuidanceConfig:
        """What the harness's Guidance flies: the service's pipeline with this config's settings."""
        return GuidanceConfig(self.setpoint_mode, self.cruise_speed_mps or 0.0, self.cruise, self.escape,
                              1.0 / self.planner_hz, self.guard)


# the thesis's setpoint (the chosen candidate point), its perfect knowledge (one bounding cylinder each) and its
# method alone, without the product's clearance guard: `companion reproduce` and the k/eta sweep fly with it
THESIS_HARNESS = HarnessConfig(setpoint_mode="position", piece_m=None, guard=False)


class FlightRecord:
    """What every flight result offers beside its samples: t_s (T,), pos_m (T, 3), sim_s and wall_s."""

    t_s: FloatArray
    pos_m: FloatArray
    sim_s: float
    wall_s: float

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    def trajectory(self) -> list[list[float]]:
        """[t, x, y, z] rows (ENU), one per physics step."""
        rows: list[list[float]] = np.column_stack([self.t_s, self.pos_m]).tolist()
        return rows


@dataclass(slots=True)
class FlightResult(FlightRecord):
    """Everything one flight produced: per-step samples, per-tick timings, outcome and metrics."""

    t_s: FloatArray
    pos_m: FloatArray
    clearance_m: FloatArray
    obstacle_pos_m: FloatArray          # (T, N, 3) obstacle centres per step
    closest_index: int                  # step of closest approach (-1 with no obstacle)
    compute_us: FloatArray
    metrics: Metrics
    planner_errors: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0


def fly(scenario: Scenario, planner: Planner, config: HarnessConfig | None = None,
        airframe: Airframe | None = None, progress: Callable[[float], None] | None = None,
        observe: TickObserver | None = None) -> FlightResult:
    """Fly `scenario` with `planner` until the goal, a collision or the time limit.

    `progress`, when given, is told the simulated time at each planner tick (a progress bar); `observe` is
    told each tick's inputs and outputs (it reads them only: the flight is the same with it or without)."""
    cfg = (config or HarnessConfig()).validate()
    af = airframe or load_airframe(cfg.airframe)
    world = scenario.world()
    goal = scenario.goal
    dt = 1.0 / cfg.physics_hz
    max_t = cfg.max_time_s or scenario.max_time_s
    n_max = math.ceil(max_t * cfg.physics_hz)
    ticks_per_step = cfg.planner_hz / cfg.physics_hz
    model = QuadModel(af, scenario.start)
    ctrl = PositionController(af)
    rate_vehicle = None
    if isinstance(planner, RatePlanner):      # attitude-rate planners fly the rate model
        from companion.vehicle.rate_vehicle import RateVehicle

        rate_vehicle = RateVehicle(af, scenario.start)
    radius = af.collision_radius_m
    guidance = Guidance(planner, af, cfg.guidance())
    n_obs = len(world)
    ts: FloatArray = np.arange(n_max + 1, dtype=np.float64) * dt
    path: list[tuple[float, float, float]] = []        # positions per step (an array at each collision test)
    obs_hist = np.empty((n_max + 1, n_obs, 3))
    compute: list[float] = []
    sp: Setpoint | None = None
    track: tuple[FloatArray | None, FloatArray | None] = (scenario.start, None)
    rates = rate_vehicle is not None           # a rate planner's own rates are flown (not a position command)
    errors = 0
    reached = False
    next_tick = 0.0
    gx, gy, gz = scenario.goal_m
    tol2 = scenario.goal_tolerance_m ** 2
    moving = world.has_moving
    seen_as = obstacle_view(world, cfg.piece_m)
    static_obstacles = seen_as(world.start_m, world.velocities(0.0)) if n_obs and not moving else None
    if not moving:                  # static centres are written once, not copied every step
        obs_hist[:] = world.start_m
    wall0 = time.perf_counter()
    i = 0
    checked = 0          # steps [0, checked) have been tested against the true geometry
    collision_at = -1
    while True:
        t = i * dt
        if moving:
            centres = obs_hist[i] = world.centres(t)
        x, y, z = model.pos if rate_vehicle is None else rate_vehicle.pos
        path.append((x, y, z))
        if (x - gx) ** 2 + (y - gy) ** 2 + (z - gz) ** 2 <= tol2:
            reached = True
        # collisions are tested in batches of steps against the true geometry (one vectorised call);
        # the flight is cut at the first contact, so the result equals testing every step
        if reached or i >= n_max or i - checked >= _BATCH or z <= radius:
            hit = _first_contact(world, np.array(path[checked:i + 1]), obs_hist[checked:i + 1], radius)
            if hit >= 0:
                collision_at = checked + hit
                break
            checked = i + 1
        if reached or i >= n_max:
            break
        if i >= next_tick:
            t_tick = next_tick * dt          # the tick's own time: it runs at the first physics step from then on
            next_tick += 1.0 / ticks_per_step
            if progress is not None:
                progress(t)
            state = model.vehicle_state(t) if rate_vehicle is None else rate_vehicle.vehicle_state(t)
            if static_obstacles is not None:
                obstacles = static_obstacles
            elif n_obs:
                obstacles = seen_as(centres, world.velocities(t))
            else:
                obstacles = Obstacles()
            out = guidance.step(t_tick, state, obstacles, goal, sp)
            compute.append(out.compute_us)
            if observe is not None:
                observe(t_tick, state, obstacles, out, guidance)
            if isinstance(out, Failed):
                if out.error is not None:            # a planner bug surfaces here (the service logs and holds)
                    raise out.error
                errors += 1
                sp = None
                track = (state.pos_m, None)                 # hold where the vehicle is
                rates = rate_vehicle is not None
            else:
                sp = out.sp
                rates = out.mode == RATES
                track = _TRACK.get(out.mode, _TRACK["position+velocity"])(out) if not rates else (None, None)
            if rate_vehicle is not None and rates:
                rate_vehicle.command(sp)
        if rate_vehicle is not None:
            if not rates and (track[0] is not None or track[1] is not None):   # the autopilot's (arrived, guarded)
                rate_vehicle.hold(track[0], dt, track[1])
            rate_vehicle.step(dt)
            i += 1
            continue
        model.step(ctrl.command(model, track[0], track[1], dt), dt)
        i += 1
    wall = time.perf_counter() - wall0
    collided = collision_at >= 0
    if collided:
        i = collision_at
        reached = False
    n = i + 1
    ts, ps, obs_hist = ts[:n], np.array(path[:n]), obs_hist[:n]
    clear = (world.surface_distance(ps, obs_hist).min(axis=1) if n_obs else np.full(n, np.inf))
    cu = np.asarray(compute)
    metrics = compute_metrics(ts, ps, clear, reached=reached, collided=collided, compute_us=cu)
    closest = int(np.argmin(clear)) if n_obs else -1
    return FlightResult(ts, ps, clear, obs_hist, closest, cu, metrics, errors, wall, float(ts[-1]))
