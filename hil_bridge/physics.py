"""PyBullet world of the bridge: ground, scenario obstacles, and one or more quadrotors as rigid bodies.

DIRECT mode (GUI optional) at the physics rate, 240 Hz by default. The vehicle is a flat cylinder of
the airframe's collision radius carrying its mass and inertia; four motor thrusts (first-order lag,
saturating at the airframe's maximum) act at the motor positions along body z, the propellers' drag
torque about body z, and linear drag on the centre of mass. Obstacles come from the same scenario
files as the fast harness; moving ones are kinematic bodies placed on their scripted paths each step.
Obstacles are rigid bodies in maximal coordinates (btRigidBody, not a one-link btMultiBody): a static
multibody costs stepSimulation about 0.45 us a step each (12 obstacles: 10.8 us a step against 6.5 us),
and the rays and the vehicle's flight are the same to the bit; the vehicle and the ground stay multibodies.
A fleet is several vehicle bodies in the one world (`Physics(..., starts_m=[...])`): each one's `Body`
(hil_bridge.body) reads its own state and contacts and casts its rays, which hit the obstacles and the other vehicles;
`step_all` applies every vehicle's motors and steps the world once. A single vehicle's calls
(`Physics.state`, `step`, ...) act on body 0.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from typing import Any

from companion.core.state import FloatArray
from companion.vehicle.airframe import GRAVITY_MPS2, Airframe
from companion.vehicle.loops import Mixer
from companion.world.scenario import Scenario
from companion.world.shapes import Shape, World
from hil_bridge.body import BODY_HEIGHT_M, Body, Contact, RigidState, spheres

try:
    import pybullet as pb
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError("hil_bridge needs PyBullet: pip install 'companion-avoid[sim]'") from e


class _Client:
    """Binds a PyBullet client id to the module's functions (set-up calls only; the step loop calls pb directly)."""

    def __init__(self, cid: int) -> None:
        self.cid = cid

    def __getattr__(self, name: str) -> Any:
        fn = getattr(pb, name)
        return lambda *a, **k: fn(*a, physicsClientId=self.cid, **k)


class Physics:
    """The PyBullet simulation; one instance per bridge. Not thread-safe (PyBullet is not).

    starts_m: one start per vehicle (None: the scenario's one start); `vehicle_names` name them in the
    others' contacts (default vehicle1..N).
    """

    def __init__(self, scenario: Scenario, airframe: Airframe, physics_hz: float = 240.0,
                 gui: bool = False, spawn_on_ground: bool = True, motion_from_start: bool = True,
                 starts_m: Sequence[Sequence[float]] | None = None,
                 vehicle_names: Sequence[str] | None = None) -> None:
        self.af = airframe
        self.dt = 1.0 / physics_hz
        self.t_s = 0.0
        self.motion_t0_s: float | None = 0.0 if motion_from_start else None
        self.cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        c = _Client(self.cid)
        self.client = c
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setTimeStep(self.dt)
        c.setPhysicsEngineParameter(numSolverIterations=10)
        self.ground = c.createMultiBody(0, c.createCollisionShape(pb.GEOM_PLANE))
        self.world = World(list(scenario.obstacles))
        self.obstacle_ids: list[int] = []
        self.obstacle_names: dict[int, str] = {}
        for i, ob in enumerate(scenario.obstacles):
            hx, hy, hz = ob.half_extents_m
            if ob.shape is Shape.BOX:
                col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz])
            elif ob.shape is Shape.SPHERE:
                col = c.createCollisionShape(pb.GEOM_SPHERE, radius=hx)
            else:
                col = c.createCollisionShape(pb.GEOM_CYLINDER, radius=hx, height=2 * hz)
            body = c.createMultiBody(0, col, basePosition=list(ob.centre_m), useMaximalCoordinates=True)
            self.obstacle_ids.append(body)
            self.obstacle_names[body] = ob.name or f"obstacle{i}"
        self.moving = [(self.obstacle_ids[i], i) for i, ob in enumerate(scenario.obstacles) if ob.moving]
        moving = {b for b, _ in self.moving}      # the still obstacles' bounding spheres (Body.ray_targets)
        self.still_spheres = spheres(self.cid, [b for b in self.obstacle_ids if b not in moving])
        # the fastest any obstacle moves on its scripted path (a bound for Body.horizon_s)
        self.obstacle_speed_mps = max([math.hypot(*ob.motion.vel_mps) if ob.motion.kind == "linear"
                                       else ob.motion.speed_mps for ob in scenario.obstacles if ob.moving],
                                      default=0.0)
        self.mixer = Mixer.of(airframe)
        starts = [tuple(scenario.start_m)] if starts_m is None else [tuple(p) for p in starts_m]
        if not starts:
            raise ValueError("a world needs at least one vehicle")
        names = list(vehicle_names) if vehicle_names is not None else [f"vehicle{i + 1}" for i in range(len(starts))]
        self.bodies: list[Body] = []
        for start_m, name in zip(starts, names, strict=True):
            col = c.createCollisionShape(pb.GEOM_CYLINDER, radius=airframe.collision_radius_m, height=BODY_HEIGHT_M)
            # on the ground below the start (the pilot or the service takes off), or at the start itself
            z0 = BODY_HEIGHT_M / 2 if spawn_on_ground else float(start_m[2])
            start = [float(start_m[0]), float(start_m[1]), z0]
            vid = c.createMultiBody(airframe.mass_kg, col, basePosition=start)
            c.changeDynamics(vid, -1, localInertiaDiagonal=list(airframe.inertia_kgm2),
                             linearDamping=0.0, angularDamping=0.0, lateralFriction=0.8)
            self.obstacle_names[vid] = name        # what another vehicle's contact says it touched
            self.bodies.append(Body(self, vid, start[2] > BODY_HEIGHT_M))
        self.vehicle = self.bodies[0].id

    # ---- the single vehicle's calls (body 0) ----------------------------------------------------------
    @property
    def thrust_n(self) -> FloatArray:
        return self.bodies[0].thrust_n

    def rotor_speeds(self) -> list[float]:
        return self.bodies[0].rotor_speeds()

    @property
    def rotor_speed_rad_s(self) -> FloatArray:
        return self.bodies[0].rotor_speed_rad_s

    def step(self, motor_cmd_n: Sequence[float] | FloatArray, st: RigidState | None = None) -> None:
        """Advance one physics step with body 0's motor thrust commands (N, each clipped)."""
        self.bodies[0].apply(motor_cmd_n, st)
        self.advance()

    def state(self) -> RigidState:
        return self.bodies[0].state()

    def contacts(self, st: RigidState | None = None) -> list[Contact]:
        return self.bodies[0].contacts(st)

    def ray_test(self, origins: FloatArray, ends: FloatArray) -> FloatArray:
        return self.bodies[0].ray_test(origins, ends)

    def ray_starts(self, origin: FloatArray, dirs: FloatArray, near_m: float) -> FloatArray:
        return self.bodies[0].ray_starts(origin, dirs, near_m)

    def ray_targets(self) -> tuple[FloatArray, FloatArray, float]:
        return self.bodies[0].ray_targets()

    @property
    def extent_m(self) -> float:
        return self.bodies[0].extent_m

    # ---- the world ------------------------------------------------------------------------------------
    def step_all(self, motor_cmds_n: Sequence[Sequence[float] | FloatArray],
                 states: Sequence[RigidState | None]) -> None:
        """Advance one physics step with every vehicle's motor commands (one list per body, in order)."""
        for body, cmd, st in zip(self.bodies, motor_cmds_n, states, strict=True):
            body.apply(cmd, st)
        self.advance()

    def advance(self) -> None:
        """The scripted obstacles to their places at the new time, then one PyBullet step."""
        cid = self.cid
        self.t_s += self.dt
        if self.moving and self.motion_t0_s is not None:
            centres = self.world.centres(self.t_s - self.motion_t0_s)
            for body, i in self.moving:
                pb.resetBasePositionAndOrientation(body, centres[i].tolist(), [0.0, 0.0, 0.0, 1.0],
                                                   physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)

    def start_motion(self) -> None:
        """Start the scenario's obstacle clock now (scripted paths run from here)."""
        if self.motion_t0_s is None:
            self.motion_t0_s = self.t_s

    def close(self) -> None:
        with contextlib.suppress(pb.error):
            pb.disconnect(physicsClientId=self.cid)
