"""One vehicle of the bridge's PyBullet world (`Body`): its rigid body and its motors' lagged thrust, the
state it reads (`RigidState`), what it touches (`Contact`, with a contact-free horizon that spares PyBullet
the query while the vehicle is provably clear), and the rays it casts.

The motors' thrust acts as one force along body z at the centre of mass plus the torques their differences
make, with linear drag on the centre of mass. Each body's rays hit the obstacles and the other vehicles,
never itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.core.frames import quat_to_rows
from companion.core.state import FloatArray
from companion.vehicle.airframe import GRAVITY_MPS2
from hil_bridge import rays

if TYPE_CHECKING:
    from hil_bridge.physics import Physics

try:
    import pybullet as pb
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError("hil_bridge needs PyBullet: pip install 'companion-avoid[sim]'") from e

BODY_HEIGHT_M = 0.1
MAX_RAY_BATCH = 16384   # PyBullet's limit on one rayTestBatch call
RAY_BOX_PAD_M = 0.05    # Bullet's broadphase box reaches this far past getAABB's (its contact margin, measured)
# a contact-free horizon (Body.contacts) keeps the hull this far from every surface: well past Bullet's contact
# breaking threshold (0.02 m) and its shapes' collision margins (0.04 m)
CONTACT_CLEAR_M = 0.25
MAX_CLEAR_S = 0.5       # the longest horizon granted at once
RECHECK_S = 0.05        # near a surface: contacts read every step, the horizon worked out again after this


@dataclass(frozen=True, slots=True)
class RigidState:
    """Vehicle state read from PyBullet: world ENU, body FLU, quaternion (w, x, y, z)."""

    t_s: float
    # vectors as floats: the scalar math every step runs (autopilot, MAVLink, ground truth) reads these
    pos_f: tuple[float, float, float]
    vel_f: tuple[float, float, float]
    quat_f: tuple[float, float, float, float]
    rates_f: tuple[float, float, float]       # body FLU angular velocity
    euler_rad: tuple[float, float, float]
    rows: list[list[float]]                   # the attitude's rotation matrix (body -> world), row by row

    # the same as arrays, built on access (the sensors and the slower streams use them)
    @property
    def pos_m(self) -> FloatArray:
        return np.array(self.pos_f)

    @property
    def vel_mps(self) -> FloatArray:
        return np.array(self.vel_f)

    @property
    def quat(self) -> FloatArray:
        return np.array(self.quat_f)

    @property
    def rates_rad_s(self) -> FloatArray:
        return np.array(self.rates_f)


@dataclass(frozen=True, slots=True)
class Contact:
    obstacle: str          # name (or index) of what the vehicle touches; "ground" for the ground plane
    speed_mps: float       # vehicle speed at contact


class Body:
    """One vehicle in the world: its rigid body, its motors' lagged thrust, its state, contacts and rays."""

    def __init__(self, physics: Physics, body_id: int, airborne: bool) -> None:
        af = physics.af
        self.physics, self.id, self.af = physics, body_id, af
        hover = af.mass_kg * GRAVITY_MPS2 / 4.0
        self._thrust: list[float] = [hover if airborne else 0.0] * 4    # each motor's thrust (N)
        self.mixer = physics.mixer
        self.dt = physics.dt
        self._alpha = self.dt / (af.motor_time_constant_s + self.dt)
        self._kf = af.max_thrust_per_motor_n / af.max_rotor_speed_rad_s ** 2
        # the contact-free horizon: no contact can exist before clear_until_s (horizon_s); worked out again at
        # recheck_s; the hull's reach from its centre, and the most its speed can grow a second
        self._clear_until_s = -math.inf
        self._recheck_s = -math.inf
        self._reach_m = math.hypot(af.collision_radius_m, BODY_HEIGHT_M / 2) + CONTACT_CLEAR_M
        self.extent_m = math.hypot(af.collision_radius_m, BODY_HEIGHT_M / 2)   # its shape's farthest point
        self._accel_max = af.max_thrust_n / af.mass_kg + GRAVITY_MPS2

    @property
    def t_s(self) -> float:
        return self.physics.t_s

    @property
    def thrust_n(self) -> FloatArray:
        """Each motor's thrust (N), after the motors' lag."""
        return np.array(self._thrust)

    def rotor_speeds(self) -> list[float]:
        kf, sqrt = self._kf, math.sqrt
        t1, t2, t3, t4 = self._thrust                # every step (the ground truth's columns)
        return [sqrt(t1 / kf) if t1 > 0.0 else 0.0, sqrt(t2 / kf) if t2 > 0.0 else 0.0,
                sqrt(t3 / kf) if t3 > 0.0 else 0.0, sqrt(t4 / kf) if t4 > 0.0 else 0.0]

    @property
    def rotor_speed_rad_s(self) -> FloatArray:
        return np.array(self.rotor_speeds())

    def apply(self, motor_cmd_n: Sequence[float] | FloatArray, st: RigidState | None = None) -> None:
        """Set this step's force and torque from the motor thrust commands (N, each clipped).

        The motors' thrust acts as one force along body z at the centre of mass plus the torques
        their differences make (the mixer's forward map), with linear drag added to the force: two
        PyBullet calls a step. `st`, when given, is the state read at the start of this step.
        """
        af = self.af
        top, alpha = af.max_thrust_per_motor_n, self._alpha
        c1, c2, c3, c4 = motor_cmd_n.tolist() if isinstance(motor_cmd_n, np.ndarray) else motor_cmd_n
        t1, t2, t3, t4 = self._thrust
        # each command within [0, top] (NaN or inf: 0), then the motor's first-order lag, unrolled
        c1 = (top if c1 > top else c1 if c1 > 0.0 else 0.0) if c1 - c1 == 0.0 else 0.0
        c2 = (top if c2 > top else c2 if c2 > 0.0 else 0.0) if c2 - c2 == 0.0 else 0.0
        c3 = (top if c3 > top else c3 if c3 > 0.0 else 0.0) if c3 - c3 == 0.0 else 0.0
        c4 = (top if c4 > top else c4 if c4 > 0.0 else 0.0) if c4 - c4 == 0.0 else 0.0
        thrust = [t1 + (c1 - t1) * alpha, t2 + (c2 - t2) * alpha, t3 + (c3 - t3) * alpha, t4 + (c4 - t4) * alpha]
        self._thrust = thrust
        st = st or self.state()
        total, tx, ty, tz = self.mixer.wrench(thrust)
        r = st.rows
        k = -af.linear_drag_per_s * af.mass_kg
        vx, vy, vz = st.vel_f
        force = [r[0][2] * total + k * vx, r[1][2] * total + k * vy, r[2][2] * total + k * vz]
        torque = [r[0][0] * tx + r[0][1] * ty + r[0][2] * tz, r[1][0] * tx + r[1][1] * ty + r[1][2] * tz,
                  r[2][0] * tx + r[2][1] * ty + r[2][2] * tz]
        cid = self.physics.cid
        pb.applyExternalForce(self.id, -1, force, st.pos_f, pb.WORLD_FRAME, physicsClientId=cid)
        pb.applyExternalTorque(self.id, -1, torque, pb.WORLD_FRAME, physicsClientId=cid)

    def state(self) -> RigidState:
        cid = self.physics.cid
        pos, orn = pb.getBasePositionAndOrientation(self.id, physicsClientId=cid)
        vel, ang = pb.getBaseVelocity(self.id, physicsClientId=cid)
        x, y, z, w = orn
        r = quat_to_rows(w, x, y, z)
        ax, ay, az = ang
        rates = (r[0][0] * ax + r[1][0] * ay + r[2][0] * az, r[0][1] * ax + r[1][1] * ay + r[2][1] * az,
                 r[0][2] * ax + r[1][2] * ay + r[2][2] * az)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return RigidState(self.physics.t_s, pos, vel, (w, x, y, z), rates, (roll, pitch, yaw), r)

    def contacts(self, st: RigidState | None = None) -> list[Contact]:
        """What the vehicle touches now. Given this step's state `st`, a lone vehicle that is provably clear
        of everything (`horizon_s`) is not asked of PyBullet again until the horizon ends: the same contacts
        (none), one PyBullet query and its status copy fewer a step."""
        ph = self.physics
        if st is not None and ph.t_s < self._clear_until_s:
            return []
        pts = pb.getContactPoints(bodyA=self.id, physicsClientId=ph.cid)
        if not pts:
            if st is not None and ph.t_s >= self._recheck_s and len(ph.bodies) == 1:
                h = self.horizon_s(st)
                self._clear_until_s = ph.t_s + h
                self._recheck_s = ph.t_s + max(h, RECHECK_S)
            return []
        vel, _ = pb.getBaseVelocity(self.id, physicsClientId=ph.cid)
        speed = math.sqrt(sum(v * v for v in vel))
        seen: dict[int, Contact] = {}
        for pt in pts:
            other = pt[2]
            if other not in seen:
                name = "ground" if other == ph.ground else ph.obstacle_names.get(other, str(other))
                seen[other] = Contact(name, speed)
        return list(seen.values())

    def horizon_s(self, st: RigidState) -> float:
        """How long no contact can begin (0 to MAX_CLEAR_S): until the hull, at the most it can speed up,
        and the obstacles, at their scripted speeds, could close the gap between them but CONTACT_CLEAR_M.

        The gap is the true-surface distance from the hull's bounding sphere to the ground and to every
        obstacle where PyBullet has put it; the vehicle's speed grows at most by its thrust plus gravity (drag
        only slows it, and nothing else pushes it without a contact). Nothing but the physics moves the vehicle
        (no teleport), so the bound holds for the whole horizon."""
        ph = self.physics
        gap = st.pos_f[2] - self._reach_m               # the ground plane: z = 0
        if gap > 0.0 and len(ph.world):
            t0 = ph.motion_t0_s                         # the movers are where Physics.advance put them
            centres = ph.world.centres(ph.t_s - t0) if ph.moving and t0 is not None else ph.world.start_m
            gap = min(gap, float(ph.world.surface_distance(np.array(st.pos_f), centres).min()) - self._reach_m)
        if gap <= 0.0:
            return 0.0
        vx, vy, vz = st.vel_f
        v = math.sqrt(vx * vx + vy * vy + vz * vz) + ph.obstacle_speed_mps
        a = self._accel_max
        return min((math.sqrt(v * v + 2.0 * a * gap) - v) / a, MAX_CLEAR_S)   # v h + a h^2 / 2 = gap

    def ray_test(self, origins: FloatArray, ends: FloatArray) -> FloatArray:
        """Hit fractions (K,) of rays from origins to ends (K, 3), 1.0 for no hit; this vehicle is ignored
        (the obstacles and every other vehicle are seen)."""
        own, cid = self.id, self.physics.cid
        frac: list[float] = []
        for s in range(0, len(origins), MAX_RAY_BATCH):     # PyBullet reads the float64 arrays as they are
            res = pb.rayTestBatch(np.ascontiguousarray(origins[s:s + MAX_RAY_BATCH], dtype=np.float64),
                                  np.ascontiguousarray(ends[s:s + MAX_RAY_BATCH], dtype=np.float64),
                                  physicsClientId=cid)
            frac += [r[2] if r[0] >= 0 and r[0] != own else 1.0 for r in res]   # (body, link, fraction, ...)
        return np.array(frac, dtype=np.float64)

    def ray_targets(self) -> tuple[FloatArray, FloatArray, float]:
        """What this body's rays can hit (hil_bridge.rays): bounding spheres (centres (N, 3), radii (N,)) of the
        obstacles (the still ones' from the start) and the other vehicles, and how near the ground plane a ray must
        come to reach it, all padded past Bullet's reach."""
        ph = self.physics
        still = ph.still_spheres
        live = spheres(ph.cid, [b for b, _ in ph.moving] + [b.id for b in ph.bodies if b is not self])
        return np.concatenate([still[0], live[0]]), np.concatenate([still[1], live[1]]), 2.0 * RAY_BOX_PAD_M

    def ray_starts(self, origin: FloatArray, dirs: FloatArray, near_m: float) -> FloatArray:
        """Where rays from `origin` along unit `dirs` (K, 3) may start (K,) so that they give what rays from
        near_m would: outside this body's broadphase box when nothing else is in it.

        A ray that starts inside a body's box is tested against the body itself, and for this cylinder that
        took PyBullet about 1.3 us a ray: 130 us a scan against 30 us from outside. When no other body (the
        ground excepted) reaches into the box, padded by Bullet's contact margin, and the box is clear of the
        ground, nothing but this body lies between near_m and the box's edge, so the rays start there.
        """
        cid, ph = self.physics.cid, self.physics
        lo, hi = pb.getAABB(self.id, physicsClientId=cid)
        pad = RAY_BOX_PAD_M
        lo_p = [lo[0] - pad, lo[1] - pad, lo[2] - pad]
        hi_p = [hi[0] + pad, hi[1] + pad, hi[2] + pad]
        if lo_p[2] <= 0.0:                     # the ground may be inside the box
            return np.full(len(dirs), near_m)
        inside = pb.getOverlappingObjects(lo_p, hi_p, physicsClientId=cid) or ()
        if any(b not in (self.id, ph.ground) for b, _ in inside):
            return np.full(len(dirs), near_m)
        out: FloatArray = np.maximum(rays.box_exit_m(origin, dirs, lo_p, hi_p), near_m)
        return out

    def start_motion(self) -> None:
        self.physics.start_motion()


def spheres(cid: int, ids: list[int]) -> tuple[FloatArray, FloatArray]:
    """The bodies' bounding spheres: centre and half-diagonal of each one's box, plus twice Bullet's reach past it."""
    boxes = np.array([pb.getAABB(b, physicsClientId=cid) for b in ids], dtype=np.float64).reshape(-1, 2, 3)
    half = (boxes[:, 1] - boxes[:, 0]) / 2.0
    return boxes[:, 0] + half, np.sqrt(np.einsum("ij,ij->i", half, half)) + 2.0 * RAY_BOX_PAD_M
