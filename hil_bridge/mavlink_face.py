"""The bridge's MAVLink face: what MAVSDK, QGroundControl and the companion need of a PX4 vehicle.

Incoming messages are dispatched through hil_bridge.mavlink_handlers' tables (`HANDLERS` by message type,
`_COMMANDS` by MAV_CMD); every COMMAND_LONG/INT gets a COMMAND_ACK, UNSUPPORTED for commands not in the table.
Messages for another system or component are ignored; malformed ones are counted and dropped, so no
input can stop the simulation. Frames are converted at this boundary only (companion.core.frames).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core import frames, signing
from hil_bridge.autopilot import Autopilot, OffboardSetpoint
from hil_bridge.body import RigidState
from hil_bridge.clock import SimClock
from hil_bridge.health import sys_status_bits
from hil_bridge.mavlink_handlers import HANDLERS
from hil_bridge.mavlink_link import Link
from hil_bridge.modes import ARMABLE_MODES, Mode, px4_custom_mode
from hil_bridge.params import ParamStore
from hil_bridge.sensors import Scan
from hil_bridge.streaming import DEFAULT_INTERVALS, link_defaults

M = mavlink
UINT16_MAX = 65535
EARTH_R_M = 6378137.0
GCS_FLUSH_S = 0.1
_STATE_MSG = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED      # the state a lockstep client answers
_STAMPED = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")


@dataclass
class Stats:
    ignored_target: int = 0
    rejected: int = 0
    handler_errors: int = 0
    setpoints: int = 0
    frame_warned: bool = False


@dataclass
class MavlinkFace:
    links: list[Link]
    autopilot: Autopilot
    params: ParamStore
    clock: SimClock
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    stats: Stats = field(default_factory=Stats)
    after_ack: list[Callable[[], None]] = field(default_factory=list)
    scheduled: list[tuple[float, Callable[[], None]]] = field(default_factory=list)
    heard_client: bool = False            # a lockstep client has spoken on one of the links
    _state: RigidState | None = None
    # the frames of the states the lockstep client has not answered, by their answers' times (repeat_state)
    _unanswered_frames: dict[float, tuple[Link, bytes]] = field(default_factory=dict)
    _ned: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None = None
    _ned_t: float = -1.0

    sensor_period_s: float = 0.05             # the sensors' own rate: sensor messages stream at most this often
    scan_range_m: tuple[float, float] = (0.1, 40.0)     # the scanner's min and max, as OBSTACLE_DISTANCE says
    scan: bool = True                         # the scanner's OBSTACLE_DISTANCE is sent ([sensors] scan)
    down_range_m: float = 8.0
    beam_range_m: float = 8.0

    def __post_init__(self) -> None:
        table = signing.StreamTable()            # one signing timestamp table across this vehicle's links
        for link in self.links:
            link.intervals_s.update(link_defaults(link, self.sensor_period_s))
            link.share_signing(table)

    # ---- input ---------------------------------------------------------------------------------
    def poll(self, links: list[Link] | None = None) -> int:
        """Read and handle everything waiting on every link (or on `links`, those select found ready);
        returns how many messages were handled.

        In stamped lockstep the pacing client's other messages (commands, mode changes) take effect
        with the setpoint they precede (SimClock.command_at), so runs stay deterministic.
        """
        n = 0
        for link in self.links if links is None else links:
            for msg in link.receive():
                n += 1
                if link.cfg.lockstep_client:
                    self.heard_client = True
                    self.clock.grant()
                    if self.clock.stamped and msg.get_type() not in _STAMPED:
                        at = self.clock.command_at(link.next_due_s.get(_STATE_MSG, self.clock.t_s))
                        self.scheduled.append((at, partial(self.handle, link, msg)))
                        continue
                self.handle(link, msg)
        return n

    def flush(self) -> None:
        """Send what every link has encoded (Link.flush); each public entry point ends with it."""
        for link in self.links:
            if link.pending:
                link.flush()

    def submit(self, time_boot_ms: int, kind: str, **fields: Any) -> None:
        """Hand a setpoint (OffboardSetpoint's kind and fields) to the autopilot: now, or (lockstep, stamped)
        at its stamp + lead, which is then its time."""
        apply_at = self.clock.grant_stamped(time_boot_ms / 1000.0)
        if apply_at is None:
            self.autopilot.offboard_setpoint(OffboardSetpoint(kind, self.clock.t_s, **fields))
        else:
            self.scheduled.append((apply_at, partial(self.autopilot.offboard_setpoint,
                                                     OffboardSetpoint(kind, apply_at, **fields))))

    def apply_due(self, t_s: float) -> None:
        """Run the scheduled setpoints and commands whose time has come (lockstep), in arrival order."""
        if not self.scheduled:
            return
        keep = []
        for at, action in self.scheduled:
            if at <= t_s + 1e-9:
                action()
            else:
                keep.append((at, action))
        self.scheduled = keep
        self.flush()

    def handle(self, link: Link, msg: Any) -> None:
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if (ts is not None and ts not in (0, link.sysid)) or (tc is not None and tc not in (0, link.compid)):
            self.stats.ignored_target += 1
            return
        handler = HANDLERS.get(msg.get_type())
        if handler is None:
            return
        try:
            handler(self, link, msg)
        except Exception:   # a hostile field must never stop the simulation
            self.stats.handler_errors += 1
        if link.pending:
            link.flush()

    @property
    def state(self) -> RigidState | None:
        """The newest simulated state published (None before the first step)."""
        return self._state

    def periodic_sender(self, msg_id: int) -> Callable[[MavlinkFace, Link, RigidState], None] | None:
        """What sends message msg_id from a state (REQUEST_MESSAGE answers with it); None: not a stream."""
        return _PERIODIC.get(msg_id)

    def ack(self, link: Link, msg: Any, result: int) -> None:
        """COMMAND_ACK for a COMMAND_LONG/INT, to its sender."""
        link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    # ---- output --------------------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        for link in self.links:
            link.mav.statustext_send(severity, text.encode()[:50])
        self.flush()

    def publish(self, st: RigidState, scan: Scan | None) -> None:
        """Send whatever is due on each link at this simulated time; scan is set when sensors ran."""
        self._state = st
        ap = self.autopilot
        for sev, text in ap.messages:
            self.statustext(sev, text)
        ap.messages.clear()
        t = st.t_s
        self._ned = None
        encoded = self._encode_scan(scan) if scan is not None else []
        lockstep = self.clock.lockstep
        for link in self.links:
            state_due = False
            for msg_id in (link.due_now(t) if t + 1e-9 >= link.earliest_s else ()):
                sender = _PERIODIC.get(msg_id)
                state_due |= msg_id == _STATE_MSG
                if sender is not None:
                    n = len(link.pending)
                    try:
                        sender(self, link, st)
                    except Exception:      # a value that will not encode must not stop the simulation
                        self.stats.handler_errors += 1
                    if msg_id == _STATE_MSG and link.cfg.lockstep_client and len(link.pending) > n:
                        self._keep_unanswered(t, link, link.pending[n])
            if scan is not None:
                self._send_scan(link, scan, encoded)
            if link.pending and (state_due or t + 1e-9 >= link.flush_due_s
                                 or (link.cfg.profile == "onboard" and (not lockstep or scan is not None))):
                link.flush()
                link.flush_due_s = t + self._hold_s(link)

    @staticmethod
    def _hold_s(link: Link) -> float:
        """How long a link's stream frames may wait to share a datagram (each sendto wakes the client).

        A ground station's: GCS_FLUSH_S. The offboard link's frames leave every step in real time. In
        lockstep they wait for the next state message (at most one state period), except a scan's, which
        leave at the scan's step: the client reads them in the same order either way, but one sent with
        the state it precedes is processed on the answer's critical path (the client decodes it and
        updates its map before it can tick on the state), one sent at once while the bridge simulates on.
        """
        if link.cfg.profile != "onboard":
            return GCS_FLUSH_S
        return link.intervals_s.get(_STATE_MSG) or DEFAULT_INTERVALS[_STATE_MSG]

    def _keep_unanswered(self, t: float, link: Link, frame: bytes) -> None:
        """A state frame went out to the lockstep client: the clock waits for its answer, and the frame is kept
        (by the answer's time) to be repeated until then."""
        at = self.clock.published(t)
        if at is not None:
            self._owed()
            self._unanswered_frames[at] = (link, frame)

    def _owed(self) -> list[tuple[float, tuple[Link, bytes]]]:
        """The kept state frames not answered yet, oldest first (the answered ones are dropped)."""
        pending = self.clock.unanswered
        frames_ = self._unanswered_frames
        for k in [k for k in frames_ if not pending or k < pending[0]]:
            del frames_[k]
        return sorted(frames_.items())

    def repeat_state(self) -> None:
        """Nothing came while the bridge waited: say where we are again, on every link.

        A lockstep client hears again every state it has not answered yet, oldest first, the same frames
        (so the same stamps): a client that is only slow, or started after those states went out, sees the
        states the flight had, never one it would not have had, so when it started or how long it took
        changes nothing. Any other link hears HEARTBEAT and LOCAL_POSITION_NED at the current time. Before
        the first step every link hears a HEARTBEAT only.
        """
        if self._state is None:
            for link in self.links:
                _heartbeat(self, link, None)
            self.flush()
            return
        owed = self._owed()
        for link in self.links:
            _heartbeat(self, link, self._state)
            frames_ = [f for _, (lk, f) in owed if lk is link]
            if frames_:
                link.pending.extend(frames_)
            else:
                _local_position(self, link, self._state)
        self.flush()

    def ned(self, st: RigidState) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(position, velocity, quaternion, body rates) in NED / FRD as floats, computed once per step: the
        autopilot's position and velocity estimate (the truth unless its profile's estimator errs), the attitude.

        The scalar forms of companion.core.frames' conversions (tests hold them equal to the array ones).
        """
        if self._ned is None or self._ned_t != st.t_s:
            (x, y, z), vel = self.autopilot.estimate(st)
            hx, hy, hz = self.autopilot.home_m.tolist()
            self._ned = (frames.enu_to_ned_xyz(x - hx, y - hy, z - hz), frames.enu_to_ned_xyz(*vel),
                         frames.quat_enu_flu_to_ned_frd_scalar(*st.quat_f), frames.flu_to_frd_xyz(*st.rates_f))
            self._ned_t = st.t_s
        return self._ned

    def _encode_scan(self, scan: Scan) -> list[tuple[int, Any, tuple[Any, ...]]]:
        """The scan's MAVLink messages, worked out once per scan for every link: (message id, class, fields)."""
        ms = self.clock.time_boot_ms
        out: list[tuple[int, Any, tuple[Any, ...]]] = []
        for value, orient, sid, top_m in ((scan.down_m, M.MAV_SENSOR_ROTATION_PITCH_270, 0, self.down_range_m),
                                          (scan.up_m, M.MAV_SENSOR_ROTATION_PITCH_90, 1, self.beam_range_m),
                                          (scan.forward_m, M.MAV_SENSOR_ROTATION_NONE, 2, self.beam_range_m)):
            if value is None:
                continue
            top_cm = min(round(top_m * 100), UINT16_MAX - 1)
            cm = UINT16_MAX if not math.isfinite(value) or value < 0 else min(round(value * 100), UINT16_MAX)
            out.append((M.MAVLINK_MSG_ID_DISTANCE_SENSOR, M.MAVLink_distance_sensor_message,
                        (ms, 5, top_cm, cm, M.MAV_DISTANCE_SENSOR_LASER, sid, orient, 0)))
        if self.scan:
            min_cm = max(round(self.scan_range_m[0] * 100), 1)
            max_cm = min(round(self.scan_range_m[1] * 100), UINT16_MAX - 2)
            d = [UINT16_MAX if v < 0 else max_cm + 1 if v != v else min(max(round(v * 100), min_cm), max_cm + 1)
                 for v in scan.scan_m.tolist()]
            d += [UINT16_MAX] * (72 - len(d))
            out.append((M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE, M.MAVLink_obstacle_distance_message,
                        (self.clock.time_usec, M.MAV_DISTANCE_SENSOR_LASER, d, int(scan.increment_deg), min_cm,
                         max_cm, scan.increment_deg, 0.0, M.MAV_FRAME_BODY_FRD)))
        if scan.points3d_frd is not None:
            for i, p in enumerate(scan.points3d_frd.tolist()):
                if all(math.isfinite(c) for c in p):
                    out.append((M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D, M.MAVLink_obstacle_distance_3d_message,
                                (ms, M.MAV_DISTANCE_SENSOR_LASER, M.MAV_FRAME_BODY_FRD, i, p[0], p[1], p[2], 0.1,
                                 20.0)))
        return out

    def _send_scan(self, link: Link, scan: Scan, encoded: list[tuple[int, Any, tuple[Any, ...]]]) -> None:
        """A fresh scan's messages, each as often as its interval asks (never faster than the sensors run)."""
        t = self.clock.t_s
        for msg_id in {mid for mid, _, _ in encoded}:
            interval = link.intervals_s.get(msg_id, self.sensor_period_s)
            due = link.sensor_due_s.get(msg_id, 0.0)
            if interval <= 0 or t + 1e-9 < due:
                continue
            link.sensor_due_s[msg_id] = max(due + interval, t) if interval > self.sensor_period_s + 1e-9 else 0.0
            for mid, cls, fields in encoded:
                if mid == msg_id:
                    link.mav.send_fields(cls, *fields)

    def latlon(self, pos_enu: np.ndarray) -> tuple[int, int, int]:
        lat = self.home_lat_deg + math.degrees(pos_enu[1] / EARTH_R_M)
        lon = self.home_lon_deg + math.degrees(pos_enu[0] / (EARTH_R_M * math.cos(math.radians(self.home_lat_deg))))
        return int(lat * 1e7), int(lon * 1e7), int((self.home_alt_m + pos_enu[2]) * 1000)


# ---- periodic senders ------------------------------------------------------------------------------
def _heartbeat(f: MavlinkFace, link: Link, st: RigidState | None) -> None:
    ap = f.autopilot
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
    status = (M.MAV_STATE_EMERGENCY if ap.crashed else M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY)
    link.mav.send_fields(M.MAVLink_heartbeat_message, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                         px4_custom_mode(ap.mode), status, 3)


def _sys_status(f: MavlinkFace, link: Link, st: RigidState) -> None:
    ap = f.autopilot
    can_arm = ap.armed or (not ap.crashed and ap.mode in ARMABLE_MODES)
    main, ext = sys_status_bits(can_arm, ap.crashed)
    link.mav.send_fields(M.MAVLink_sys_status_message, main.present, main.enabled, main.health, 100, 11100, 500, 90,
                         0, 0, 0, 0, 0, 0, ext.present, ext.enabled, ext.health)


def _extended(f: MavlinkFace, link: Link, st: RigidState) -> None:
    ap = f.autopilot
    landed = (M.MAV_LANDED_STATE_ON_GROUND if ap.landed or not ap.armed else
              M.MAV_LANDED_STATE_TAKEOFF if ap.mode is Mode.AUTO_TAKEOFF else
              M.MAV_LANDED_STATE_LANDING if ap.mode is Mode.AUTO_LAND else M.MAV_LANDED_STATE_IN_AIR)
    link.mav.send_fields(M.MAVLink_extended_sys_state_message, M.MAV_VTOL_STATE_UNDEFINED, landed)


def _local_position(f: MavlinkFace, link: Link, st: RigidState) -> None:
    p, v, _, _ = f.ned(st)
    link.mav.send_fields(M.MAVLink_local_position_ned_message, f.clock.time_boot_ms, *p, *v)


def _attitude(f: MavlinkFace, link: Link, st: RigidState) -> None:
    _, _, q, w = f.ned(st)
    r, p, y = frames.quat_to_euler(q)
    link.mav.send_fields(M.MAVLink_attitude_message, f.clock.time_boot_ms, r, p, y, *w)


def _attitude_q(f: MavlinkFace, link: Link, st: RigidState) -> None:
    _, _, q, w = f.ned(st)
    link.mav.send_fields(M.MAVLink_attitude_quaternion_message, f.clock.time_boot_ms, *q, *w)


def _global_position(f: MavlinkFace, link: Link, st: RigidState) -> None:
    est_pos, est_vel = f.autopilot.estimate(st)          # the estimate, as LOCAL_POSITION_NED; GPS_RAW_INT: truth
    pos = np.array(est_pos)
    lat, lon, alt = f.latlon(pos)
    v = frames.enu_to_ned(np.array(est_vel)) * 100
    hdg = int(math.degrees(frames.yaw_enu_to_ned(st.euler_rad[2])) % 360 * 100)
    rel = int((pos[2] - f.autopilot.home_m[2]) * 1000)
    link.mav.send_fields(M.MAVLink_global_position_int_message, f.clock.time_boot_ms, lat, lon, alt, rel,
                         int(v[0]), int(v[1]), int(v[2]), hdg)


def _home(f: MavlinkFace, link: Link, st: RigidState) -> None:
    lat, lon, alt = f.latlon(f.autopilot.home_m)
    link.mav.home_position_send(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, f.clock.time_usec)


def _battery(f: MavlinkFace, link: Link, st: RigidState) -> None:
    link.mav.battery_status_send(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500,
                                 [11100] + [UINT16_MAX] * 9, 500, -1, -1, 90)


def _gps(f: MavlinkFace, link: Link, st: RigidState) -> None:
    lat, lon, alt = f.latlon(st.pos_m)
    speed = int(math.hypot(st.vel_mps[0], st.vel_mps[1]) * 100)
    link.mav.send_fields(M.MAVLink_gps_raw_int_message, f.clock.time_usec, M.GPS_FIX_TYPE_3D_FIX, lat, lon, alt,
                         80, 100, speed, UINT16_MAX, 12)


_PERIODIC: dict[int, Callable[[MavlinkFace, Link, RigidState], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat, M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_q,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position, M.MAVLINK_MSG_ID_HOME_POSITION: _home,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: _battery, M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps,
}


