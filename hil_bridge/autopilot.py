"""Emulated autopilot with PX4's MAVLink face, flying one of the autopilot profiles (companion.vehicle.profile).

Profile `ardrone`: position -> velocity -> attitude (companion.vehicle.model.PositionController, the same
outer loops the fast harness flies) -> the AR.Drone firmware (companion.vehicle.loops, shared with the harness
and the training dynamics) under this bridge's parameters: tilt, vertical-speed and yaw-rate limits,
attitude -> body-rate -> torque, collective from the vertical-speed loop -> mixer.
Profiles `px4` and `ardupilot`: PX4's PositionControl (companion.vehicle.px4_control) or ArduCopter's
AC_PosControl (companion.vehicle.ardupilot_control) give attitude + collective thrust, then the same
attitude -> rate -> torque loops and mixer (`thrust_firmware`), under the profile's tilt and rate limits.
The autopilot flies its estimate (companion.vehicle.estimator: the truth plus a drifting bias and noise, for
the px4 and ardupilot profiles by default), as a real one flies its EKF's: holds, takeoff targets and
setpoints are in the estimate's frame; contacts and the landing detector feel the truth. With the `ardupilot`
profile only the position loop and the parameters are ArduCopter's: modes, heartbeat and commands stay PX4's.
Here: modes, parameters.
Modes are a table (hil_bridge.modes): what each mode flies is `_FLY[mode]`, what entering it needs
is `ENTRY_GUARDS[mode]`. OFFBOARD is taken, as PX4's commander does, as soon as an offboard setpoint
younger than COM_OF_LOSS_T has arrived; none for COM_OF_LOSS_T in OFFBOARD is the offboard-loss failsafe
(COM_OBL_ACT). A collision disarms and says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.core.state import FloatArray
from companion.vehicle.airframe import Airframe
from companion.vehicle.ardupilot_control import ArduCopterPosControl
from companion.vehicle.estimator import Estimator
from companion.vehicle.loops import attitude_rates, clip, collective_n, pull_back, rate_torque_nm
from companion.vehicle.model import AttitudeCommand, PositionController
from companion.vehicle.profile import AutopilotProfile, load_profile
from companion.vehicle.px4_control import NAN, Px4PositionControl, ThrustSetpoint, Vec3
from hil_bridge.body import BODY_HEIGHT_M, Body, Contact, RigidState
from hil_bridge.modes import ARMABLE_MODES, ENTRY_GUARDS, Mode
from hil_bridge.params import ParamStore
from hil_bridge.physics import Physics

CRASH_SPEED_MPS = 2.0     # touching the ground faster than this is a crash
MAX_TAKEOFF_M = 100.0     # the bridge refuses a takeoff higher above home (PX4 leaves that to its geofence)
HOLDS = (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND)   # modes that stop where the vehicle can, and stay


def inner_limits(profile: AutopilotProfile, params: dict[str, float]) -> tuple[float, float]:
    """The tilt limit (rad) and roll/pitch rate limit (rad/s) of a thrust-vector profile's attitude loops."""
    if profile.controller == "px4":
        rate = min(params["MC_ROLLRATE_MAX"], params["MC_PITCHRATE_MAX"])
        return math.radians(params["MPC_TILTMAX_AIR"]), math.radians(rate) if rate > 0 else math.inf
    return math.radians(params["ANGLE_MAX"] / 100.0), math.inf


@dataclass(frozen=True, slots=True)
class OffboardSetpoint:
    """One offboard setpoint in the internal frame (ENU / FLU), as decoded by the MAVLink face.

    kind: 'pos', 'vel', 'posvel' or 'rates'. Fields not used by the kind are None.
    """

    kind: str
    t_s: float
    pos_m: FloatArray | None = None
    vel_mps: FloatArray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    rates_rad_s: FloatArray | None = None
    thrust: float | None = None


@dataclass(slots=True)
class Autopilot:
    af: Airframe
    params: ParamStore
    physics: Physics | Body
    mode: Mode = Mode.POSCTL
    armed: bool = False
    crashed: bool = False
    landed: bool = True
    home_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    hold_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    hold_yaw: float = 0.0
    takeoff_alt_m: float = 2.5
    setpoint: OffboardSetpoint | None = None
    messages: list[tuple[int, str]] = field(default_factory=list)   # (severity, text) to send
    armed_at: float = 0.0
    landed_since: float = 0.0
    failsafe_at: float | None = None          # simulated time of the last offboard-loss failsafe
    last_setpoint_t: float = -math.inf        # when the newest offboard setpoint took effect
    profile: AutopilotProfile | None = None   # None: ardrone
    estimator: Estimator | None = None        # None: the autopilot flies the truth
    _pc: PositionController | None = None     # the ardrone profile's cascade
    _tc: Px4PositionControl | ArduCopterPosControl | None = None     # a thrust-vector profile's
    _est_t: float = math.nan
    _est: tuple[Vec3, Vec3] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _vz_prev: float = math.nan
    _accel_up: float = 0.0

    def __post_init__(self) -> None:
        if self.profile is None:
            self.profile = load_profile("ardrone")
        kind = self.profile.controller
        if kind == "ardrone":
            self._pc = PositionController(self.af)
        else:
            self._tc = Px4PositionControl() if kind == "px4" else ArduCopterPosControl()
        st = self.physics.state()
        self.home_m = np.array([st.pos_m[0], st.pos_m[1], 0.0])
        self.hold_m = self._pos(st)
        if self._tc is not None:
            self._tc.start(*self.estimate(st))
        self.landed = st.pos_m[2] <= BODY_HEIGHT_M
        if not self.landed:            # a scenario that starts in the air starts armed and holding
            self.armed = True
            self.mode = Mode.AUTO_LOITER

    # ---- the estimate --------------------------------------------------------------------------
    def estimate(self, st: RigidState) -> tuple[Vec3, Vec3]:
        """The autopilot's position and velocity estimate (ENU) at state st: the truth, or the estimator's
        output, moved on once per physics step (the MAVLink face reports the same values)."""
        if self._est_t != st.t_s:
            self._est_t = st.t_s
            self._est = (st.pos_f, st.vel_f) if self.estimator is None else self.estimator.step(st.pos_f, st.vel_f)
        return self._est

    def _pos(self, st: RigidState) -> FloatArray:
        return np.array(self.estimate(st)[0])

    # ---- commands -----------------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text[:50]))

    def request_mode(self, target: Mode) -> str | None:
        """Switch modes; None on success, else why not."""
        refusal = ENTRY_GUARDS[target](self)
        if refusal is not None:
            return refusal.reason
        if target is Mode.AUTO_TAKEOFF and self.mode is not Mode.AUTO_TAKEOFF:
            return self.takeoff(None)        # as NAV_TAKEOFF without an altitude: climb to MIS_TAKEOFF_ALT
        self._enter(target)
        return None

    def _enter(self, target: Mode) -> None:
        """Switch to `target`; a hold (or another mode) starts from where the vehicle is: with a thrust-vector
        profile, where its autopilot would stop (PX4's braking distance, ArduCopter's stopping point), the
        autonomous path from the vehicle's current motion."""
        st = self.physics.state()
        if target in HOLDS or target is not self.mode:
            if self._tc is None:
                self.hold_m = self._pos(st)
            else:
                pos, vel = self.estimate(st)
                self.hold_m = np.array(self._tc.stop_point(pos, vel, self.params.values) if target in HOLDS
                                       else pos)
            self.hold_yaw = st.euler_rad[2]
        if self._tc is not None:
            self._tc.start(*self.estimate(st))
        self.mode = target

    def arm(self, t_s: float) -> str | None:
        if self.crashed:
            return "crashed: restart the bridge"
        if self.mode not in ARMABLE_MODES:
            return f"cannot arm in {self.mode.value}"
        if self.armed:
            return None
        self.armed = True
        self.armed_at = t_s
        self._enter(self.mode)
        self.say(6, "Armed by external command")
        return None

    def disarm(self, force: bool = False) -> str | None:
        if not self.armed:
            return None
        if not self.landed and not force:
            return "in air: disarm refused (force with 21196)"
        self.armed = False
        self.say(6, "Disarmed by external command")
        return None

    def takeoff(self, target_above_home_m: float | None) -> str | None:
        """Take off as PX4's navigator does: to target_above_home_m (None: the default), raised to at least
        MIS_TAKEOFF_ALT above where the vehicle is (above home while landed), saying so; None or why not."""
        if not self.armed:
            return "arm first"
        st = self.physics.state()
        here = self._pos(st)
        default_m = self.params["MIS_TAKEOFF_ALT"]
        least_m = (0.0 if self.landed else here[2] - self.home_m[2]) + default_m
        if target_above_home_m is None:
            self.say(6, f"Using minimum takeoff altitude: {default_m:.2f} m")
            target_above_home_m = least_m
        elif target_above_home_m > MAX_TAKEOFF_M:
            return f"{target_above_home_m:.0f} m above home > {MAX_TAKEOFF_M:.0f} m"
        elif target_above_home_m < least_m:
            if target_above_home_m < least_m - 0.1:         # PX4 does not complain about less than 10 cm
                self.say(2, f"Using minimum takeoff altitude: {default_m:.2f} m")
            target_above_home_m = least_m
        self.takeoff_alt_m = target_above_home_m
        self._enter(Mode.AUTO_TAKEOFF)
        self.hold_m = np.array([here[0], here[1], self.home_m[2] + self.takeoff_alt_m])
        return None

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        self.last_setpoint_t = sp.t_s
        self.setpoint = sp

    def offboard_available(self) -> bool:
        """PX4's offboard check: a setpoint has arrived and is younger than COM_OF_LOSS_T (one is enough)."""
        return self.setpoint is not None and self.physics.t_s < self.last_setpoint_t + self.params["COM_OF_LOSS_T"]

    # ---- the loop ------------------------------------------------------------------------------
    def update(self, st: RigidState, contacts: list[Contact]) -> list[float]:
        """Motor thrust commands for this step (zeros while disarmed)."""
        t = st.t_s
        self._watch(st, contacts)
        if self._tc is not None:        # the IMU's vertical acceleration (ArduCopter's throttle loop)
            vz = st.vel_f[2]
            self._accel_up = 0.0 if self._vz_prev != self._vz_prev else (vz - self._vz_prev) / self.physics.dt
            self._vz_prev = vz
            if self.landed:             # nothing winds up against the ground
                self._tc.relax()
        if not self.armed:
            return [0.0, 0.0, 0.0, 0.0]
        if self.mode is Mode.OFFBOARD and t - self.last_setpoint_t > self.params.values["COM_OF_LOSS_T"]:
            self.failsafe_at = t
            hold = self.params["COM_OBL_ACT"] == 1
            self.say(4, "Failsafe: offboard lost, " + ("holding position" if hold else "landing"))
            self._enter(Mode.AUTO_LOITER if hold else Mode.AUTO_LAND)
        return _FLY[self.mode](self, st)

    def _watch(self, st: RigidState, contacts: list[Contact]) -> None:
        t = st.t_s
        for c in contacts:
            if c.obstacle != "ground" or c.speed_mps > CRASH_SPEED_MPS:
                if not self.crashed:
                    self.crashed = True
                    self.armed = False
                    self.say(2, f"Crash: collision with {c.obstacle}, disarmed")
                return
        on_ground = st.pos_f[2] <= BODY_HEIGHT_M / 2 + 0.03 and abs(st.vel_f[2]) < 0.3
        if on_ground and not self.landed:
            self.landed_since = t
        self.landed = on_ground and (self.mode is not Mode.AUTO_TAKEOFF or not self.armed)
        if not self.armed:
            return
        if self.landed and self.mode is Mode.AUTO_LAND:
            d = self.params["COM_DISARM_LAND"]
            if d >= 0 and t - self.landed_since >= d:
                self.armed = False
                self.say(6, "Landing detected, disarmed")
        elif self.landed and self.mode is not Mode.AUTO_TAKEOFF and self.mode is not Mode.OFFBOARD:
            d = self.params["COM_DISARM_PRFLT"]
            if d >= 0 and t - self.armed_at >= d and t - self.landed_since >= d:
                self.armed = False
                self.say(6, "Disarmed: no takeoff")

    def _track(self, st: RigidState, pos_sp: FloatArray | None, vel_ff: FloatArray | None,
               yaw_sp: float, vz_limit: float | None = None, yaw_rate: float | None = None) -> list[float]:
        """Follow a position and/or velocity (NaN axes: not commanded) at a held heading or a yaw rate."""
        assert self._pc is not None
        self._pc.yaw_sp_rad = yaw_sp
        pos, vel = self.estimate(st)
        cmd = self._pc.command_from(pos, vel, st.euler_rad[2], pos_sp, vel_ff, self.physics.dt)
        if vz_limit is not None or yaw_rate is not None:
            vz = cmd.vz_mps if vz_limit is None else clip(cmd.vz_mps, vz_limit)
            cmd = AttitudeCommand(cmd.roll_rad, cmd.pitch_rad, vz, cmd.yaw_rate_rad_s if yaw_rate is None
                                  else yaw_rate)
        return self.firmware(st, cmd)

    def _fly(self, st: RigidState, pos_sp: Vec3, vel_sp: Vec3, yaw_sp: float, yaw_rate: float = NAN, *,
             auto: bool = False, up_mps: float | None = None) -> list[float]:
        """A thrust-vector profile's step: its position controller on the estimate, then `thrust_firmware`."""
        tc = self._tc
        pos, vel = self.estimate(st)
        roll, pitch, yaw = st.euler_rad
        if isinstance(tc, ArduCopterPosControl):
            cmd = tc.fly(pos, vel, yaw, pos_sp, vel_sp, yaw_sp, yaw_rate, self.params.values, self.physics.dt,
                         auto=auto, up_mps=up_mps, accel_up=self._accel_up, cos_tilt=math.cos(roll) * math.cos(pitch))
        else:
            assert tc is not None
            cmd = tc.fly(pos, vel, yaw, pos_sp, vel_sp, yaw_sp, yaw_rate, self.params.values, self.physics.dt,
                         auto=auto, up_mps=up_mps)
        return self.thrust_firmware(st, cmd)

    def thrust_firmware(self, st: RigidState, cmd: ThrustSetpoint) -> list[float]:
        """Attitude -> rate -> torque (companion.vehicle.loops) under the profile's tilt and rate limits, the
        collective as asked, then the mixer."""
        assert self.profile is not None
        tilt, rate_max = inner_limits(self.profile, self.params.values)
        roll, pitch, _ = st.euler_rad
        p_sp, q_sp = attitude_rates(cmd.roll_rad, cmd.pitch_rad, roll, pitch, tilt)
        rates_sp = (clip(p_sp, rate_max), clip(q_sp, rate_max), cmd.yaw_rate_rad_s)
        torque = rate_torque_nm(self.af.inertia_kgm2, rates_sp, st.rates_f)
        return self.physics.mixer.allocate(cmd.thrust * self.af.max_thrust_n, torque)

    def firmware(self, st: RigidState, cmd: AttitudeCommand) -> list[float]:
        """The AR.Drone control interface: the parameters' limits on companion.vehicle.loops, then the mixer."""
        params = self.params.values          # the dict itself: three reads a step
        tilt = math.radians(params["ARD_TILT_MAX"])
        roll, pitch, _ = st.euler_rad
        p_sp, q_sp = attitude_rates(cmd.roll_rad, cmd.pitch_rad, roll, pitch, tilt)
        rates_sp = (p_sp, q_sp, clip(cmd.yaw_rate_rad_s, math.radians(params["ARD_YAWRATE_MAX"])))
        collective = collective_n(cmd.vz_mps, st.vel_f[2], math.cos(roll) * math.cos(pitch), self.af,
                                  params["ARD_VZ_MAX"])
        torque = rate_torque_nm(self.af.inertia_kgm2, rates_sp, st.rates_f)
        return self.physics.mixer.allocate(collective, torque)

    def fly_rates(self, st: RigidState, sp: OffboardSetpoint) -> list[float]:
        """Body rates + normalised thrust. ardrone: the firmware's tilt limit still holds (its pull back);
        px4 and ardupilot pass the rates to their rate loops as they come, as both autopilots do."""
        p, q, r = (0.0, 0.0, 0.0) if sp.rates_rad_s is None else sp.rates_rad_s.tolist()
        if self._tc is None:
            tilt = math.radians(self.params["ARD_TILT_MAX"])
            roll, pitch, _ = st.euler_rad
            rates_sp = (pull_back(p, roll, tilt), pull_back(q, pitch, tilt),
                        clip(r, math.radians(self.params["ARD_YAWRATE_MAX"])))
        else:
            rates_sp = (p, q, r)
        thrust = 0.0 if sp.thrust is None else max(0.0, min(1.0, sp.thrust))
        torque = rate_torque_nm(self.af.inertia_kgm2, rates_sp, st.rates_f)
        return self.physics.mixer.allocate(thrust * self.af.max_thrust_n, torque)


_NAN3: Vec3 = (NAN, NAN, NAN)


def _hold(ap: Autopilot, st: RigidState) -> list[float]:
    if ap._tc is not None:
        hx, hy, hz = ap.hold_m.tolist()
        return ap._fly(st, (hx, hy, hz), _NAN3, ap.hold_yaw, auto=True)
    return ap._track(st, ap.hold_m, None, ap.hold_yaw)


def _takeoff(ap: Autopilot, st: RigidState) -> list[float]:
    if abs(ap.estimate(st)[0][2] - ap.hold_m[2]) < 0.1:
        ap._enter(Mode.AUTO_LOITER)
        ap.hold_m[2] = ap.home_m[2] + ap.takeoff_alt_m
        return _hold(ap, st)
    if ap._tc is not None:
        hx, hy, hz = ap.hold_m.tolist()
        return ap._fly(st, (hx, hy, hz), _NAN3, ap.hold_yaw, auto=True, up_mps=ap.params["MPC_TKO_SPEED"])
    return ap._track(st, ap.hold_m, None, ap.hold_yaw, ap.params["MPC_TKO_SPEED"])


def _land(ap: Autopilot, st: RigidState) -> list[float]:
    if ap._tc is not None:
        return ap._fly(st, (float(ap.hold_m[0]), float(ap.hold_m[1]), NAN),
                       (0.0, 0.0, -ap.params["MPC_LAND_SPEED"]), ap.hold_yaw, auto=True)
    target = np.array([ap.hold_m[0], ap.hold_m[1], ap.estimate(st)[0][2]])
    cmd_vel = np.array([0.0, 0.0, -ap.params["MPC_LAND_SPEED"]])
    return ap._track(st, target, cmd_vel, ap.hold_yaw)


def _vec(a: FloatArray | None) -> Vec3:
    if a is None:
        return _NAN3
    x, y, z = a.tolist()
    return (x, y, z)


def _offboard(ap: Autopilot, st: RigidState) -> list[float]:
    sp = ap.setpoint
    if sp is None:
        return _hold(ap, st)
    if sp.kind == "rates":
        return ap.fly_rates(st, sp)
    if sp.yaw_rate_rad_s is not None:         # a yaw rate: the heading held is wherever the turn stops
        ap.hold_yaw = st.euler_rad[2]
    yaw = ap.hold_yaw if sp.yaw_rad is None else sp.yaw_rad
    pos = sp.pos_m if sp.kind in ("pos", "posvel") else None
    vel = sp.vel_mps if sp.kind in ("vel", "posvel") else None
    if pos is None and vel is None:
        return _hold(ap, st)
    if ap._tc is not None:
        rate = NAN if sp.yaw_rate_rad_s is None else sp.yaw_rate_rad_s
        return ap._fly(st, _vec(pos), _vec(vel), yaw, rate)
    return ap._track(st, pos, vel, yaw, yaw_rate=sp.yaw_rate_rad_s)


_FLY: dict[Mode, Callable[[Autopilot, RigidState], list[float]]] = {
    Mode.POSCTL: _hold, Mode.AUTO_LOITER: _hold, Mode.AUTO_TAKEOFF: _takeoff,
    Mode.AUTO_LAND: _land, Mode.OFFBOARD: _offboard,
}
