"""Handlers for what the bridge receives, as tables: by message type, and COMMAND_LONG/INT by MAV_CMD."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core import frames
from hil_bridge.modes import Mode, mode_from_custom, mode_from_px4
from hil_bridge.streaming import CAPABILITIES, STREAMABLE, link_defaults

if TYPE_CHECKING:
    from hil_bridge.mavlink_face import MavlinkFace
    from hil_bridge.mavlink_link import Link

M = mavlink
FORCE_DISARM = 21196
ACCEPTED: int = int(M.MAV_RESULT_ACCEPTED)
DENIED: int = int(M.MAV_RESULT_DENIED)
UNSUPPORTED: int = int(M.MAV_RESULT_UNSUPPORTED)
POS_IGNORE = 1 | 2 | 4
VEL_IGNORE = 8 | 16 | 32
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048
ATT_RATES_IGNORE = 1 | 2 | 4
ATT_IGNORE = 128
Command = Callable[["MavlinkFace", "Link", Any], int]


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _refused(f: MavlinkFace, what: str, why: str | None) -> int:
    """ACCEPTED, or DENIED with a STATUSTEXT saying why, for an autopilot call's refusal reason."""
    if why:
        f.statustext(4, f"{what} denied: {why}")
        return DENIED
    return ACCEPTED


# ---- commands ---------------------------------------------------------------------------------------
def _arm(f: MavlinkFace, link: Link, msg: Any) -> int:
    if not _finite(msg.param1) or msg.param1 not in (0.0, 1.0):
        return DENIED
    ap = f.autopilot
    force = math.isfinite(msg.param2) and int(msg.param2) == FORCE_DISARM     # unused params may be NaN
    if msg.param1 == 1.0:
        return _refused(f, "Arming", ap.arm(f.clock.t_s))
    return _refused(f, "Disarm", ap.disarm(force=force))


def _set_mode(f: MavlinkFace, link: Link, msg: Any) -> int:
    if not _finite(msg.param1, msg.param2):
        return DENIED
    if not math.isfinite(msg.param3):
        msg.param3 = 0.0
    if not int(msg.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return UNSUPPORTED
    mode = mode_from_px4(int(msg.param2), int(msg.param3))
    if mode is None:
        return UNSUPPORTED
    return _refused(f, f"Mode {mode.value}", f.autopilot.request_mode(mode))


def _takeoff(f: MavlinkFace, link: Link, msg: Any) -> int:
    """PX4's NAV_TAKEOFF: param7 is the altitude AMSL (NaN: MIS_TAKEOFF_ALT); position and yaw are kept."""
    above_home = msg.param7 - f.home_alt_m if math.isfinite(msg.param7) else None
    return _refused(f, "Takeoff", f.autopilot.takeoff(above_home))


def _land(f: MavlinkFace, link: Link, msg: Any) -> int:
    return ACCEPTED if f.autopilot.request_mode(Mode.AUTO_LAND) is None else DENIED


def _message_interval(f: MavlinkFace, link: Link, msg: Any) -> int:
    if not _finite(msg.param1, msg.param2):
        return DENIED
    mid, us = int(msg.param1), float(msg.param2)
    if mid not in STREAMABLE:                 # AUTOPILOT_VERSION and the like: REQUEST_MESSAGE, not a stream
        return UNSUPPORTED
    if us == -1:
        link.set_interval(mid, 0.0, f.clock.t_s)
    elif us == 0:                             # "the default": this link's own (a GCS link streams less)
        link.set_interval(mid, link_defaults(link, f.sensor_period_s).get(mid, 0.05), f.clock.t_s)
    elif us > 0:
        link.set_interval(mid, max(us * 1e-6, 1.0 / 1000.0), f.clock.t_s)
    else:
        return DENIED
    return ACCEPTED


def _get_message_interval(f: MavlinkFace, link: Link, msg: Any) -> int:
    """MESSAGE_INTERVAL after the ACK: the interval in force on this link (-1: off, 0: not a stream)."""
    if not math.isfinite(msg.param1):
        return DENIED
    mid = int(msg.param1)
    if mid not in STREAMABLE:
        us = 0
    else:
        s = link.intervals_s.get(mid, 0.0)
        us = -1 if s <= 0 else round(s * 1e6)
    f.after_ack.append(lambda: link.mav.message_interval_send(mid, us))
    return ACCEPTED


def _request_message(f: MavlinkFace, link: Link, msg: Any) -> int:
    if not math.isfinite(msg.param1):
        return DENIED
    mid = int(msg.param1)
    if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        f.after_ack.append(lambda: _autopilot_version(f, link))
        return ACCEPTED
    sender = f.periodic_sender(mid)
    state = f.state
    if sender is None or state is None:
        return UNSUPPORTED
    f.after_ack.append(lambda: sender(f, link, state))
    return ACCEPTED


def _capabilities(f: MavlinkFace, link: Link, msg: Any) -> int:
    f.after_ack.append(lambda: _autopilot_version(f, link))
    return ACCEPTED


def _autopilot_version(f: MavlinkFace, link: Link) -> None:
    version = (1 << 24) | (15 << 16) | (0 << 8) | 255   # reported as PX4 v1.15.0 release
    link.mav.autopilot_version_send(CAPABILITIES, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                    0x00A2D0_0E02)


_COMMANDS: dict[int, Command] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    M.MAV_CMD_DO_SET_MODE: _set_mode,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
}


def _command(f: MavlinkFace, link: Link, msg: Any) -> None:
    cmd = _COMMANDS.get(msg.command)
    result = UNSUPPORTED if cmd is None else cmd(f, link, msg)
    f.ack(link, msg, result)
    for send in f.after_ack:            # requested messages follow their ACK
        send()
    f.after_ack.clear()


def _command_int(f: MavlinkFace, link: Link, msg: Any) -> None:
    # COMMAND_INT carries params 5/6 as integers (x, y) and 7 as z: map to the COMMAND_LONG shape
    class _AsLong:
        command = msg.command
        param1, param2, param3, param4 = msg.param1, msg.param2, msg.param3, msg.param4
        param5, param6, param7 = float(msg.x), float(msg.y), msg.z

        @staticmethod
        def get_srcSystem() -> int:
            return int(msg.get_srcSystem())

        @staticmethod
        def get_srcComponent() -> int:
            return int(msg.get_srcComponent())

    _command(f, link, _AsLong)


# ---- setpoints ----------------------------------------------------------------------------------------
def _rotated(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A body-frame vector with ignored (NaN) axes turned by the heading: x and y mix, so either ignored
    leaves both ignored; z is its own."""
    out: np.ndarray = rot @ np.nan_to_num(v, nan=0.0)
    if not (math.isfinite(v[0]) and math.isfinite(v[1])):
        out[:2] = math.nan
    if not math.isfinite(v[2]):
        out[2] = math.nan
    return out


def _position_target(f: MavlinkFace, link: Link, msg: Any) -> None:
    st = f.state
    if st is None:
        return
    mask = msg.type_mask
    frame = msg.coordinate_frame
    # per axis, as PX4: x y z position bits 1 2 4, velocity 8 16 32; an ignored axis is NaN here (straight-line
    # scalars: this runs for every setpoint the client streams)
    ox, oy, oz, ovx, ovy, ovz = not mask & 1, not mask & 2, not mask & 4, not mask & 8, not mask & 16, not mask & 32
    use_pos, use_vel = ox or oy or oz, ovx or ovy or ovz
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED) or not (use_pos or use_vel):
        f.stats.rejected += 1
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED) and not f.stats.frame_warned:
            f.stats.frame_warned = True
            f.statustext(M.MAV_SEVERITY_WARNING, f"offboard: frame {frame} not supported")
        return
    x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
    fin = math.isfinite
    if (ox and not fin(x)) or (oy and not fin(y)) or (oz and not fin(z)) or (ovx and not fin(vx)) \
            or (ovy and not fin(vy)) or (ovz and not fin(vz)):
        f.stats.rejected += 1
        return
    nan = math.nan
    pos_v = (x if ox else nan, y if oy else nan, z if oz else nan) if use_pos else None
    vel_v = (vx if ovx else nan, vy if ovy else nan, vz if ovz else nan) if use_vel else None
    yaw = msg.yaw if not mask & YAW_IGNORE else None
    yaw_rate = msg.yaw_rate if yaw is None and not mask & YAW_RATE_IGNORE else None
    if yaw is not None and not math.isfinite(yaw):
        yaw = None
    if yaw_rate is not None and not math.isfinite(yaw_rate):
        yaw_rate = None
    if frame == M.MAV_FRAME_BODY_NED:   # offsets and velocities along the current heading
        h = frames.yaw_enu_to_ned(st.euler_rad[2])
        rot = np.array([[math.cos(h), -math.sin(h), 0.0], [math.sin(h), math.cos(h), 0.0], [0.0, 0.0, 1.0]])
        here = frames.enu_to_ned(st.pos_m - f.autopilot.home_m)
        pos_v = None if pos_v is None else tuple((here + _rotated(rot, np.array(pos_v))).tolist())
        vel_v = None if vel_v is None else tuple(_rotated(rot, np.array(vel_v)).tolist())
        yaw = None if yaw is None else h + yaw
    kind = "posvel" if pos_v is not None and vel_v is not None else "pos" if pos_v is not None else "vel"
    f.stats.setpoints += 1
    pos_m = None
    if pos_v is not None:                       # NED from home -> ENU
        (e, n, u), (hx, hy, hz) = frames.ned_to_enu_xyz(*pos_v), f.autopilot.home_m.tolist()
        pos_m = np.array((e + hx, n + hy, u + hz))
    f.submit(msg.time_boot_ms, kind, pos_m=pos_m,
             vel_mps=None if vel_v is None else np.array(frames.ned_to_enu_xyz(*vel_v)),
             yaw_rad=None if yaw is None else frames.yaw_ned_to_enu(yaw),
             yaw_rate_rad_s=None if yaw_rate is None else -yaw_rate)    # NED (clockwise) -> ENU (counter-clockwise)


def _attitude_target(f: MavlinkFace, link: Link, msg: Any) -> None:
    mask = msg.type_mask
    rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
    if mask & ATT_RATES_IGNORE or not mask & ATT_IGNORE or not np.all(np.isfinite(rates)) \
            or not math.isfinite(msg.thrust) or not 0.0 <= msg.thrust <= 1.0:
        f.stats.rejected += 1       # only body rates + thrust are supported, as the GNN sends
        return
    f.stats.setpoints += 1
    f.submit(msg.time_boot_ms, "rates", rates_rad_s=frames.frd_to_flu(rates), thrust=float(msg.thrust))


# ---- parameters and housekeeping ---------------------------------------------------------------------
def _param_value(f: MavlinkFace, link: Link, name: str) -> None:
    spec = f.params.specs[name]
    value = f.params[name]
    if spec.is_int:   # PX4 sends INT32 parameters bytewise in the float field
        value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        ptype = M.MAV_PARAM_TYPE_INT32
    else:
        ptype = M.MAV_PARAM_TYPE_REAL32
    link.mav.param_value_send(name.encode(), value, ptype, len(f.params.names), f.params.names.index(name))


def _param_list(f: MavlinkFace, link: Link, msg: Any) -> None:
    for name in f.params.names:
        _param_value(f, link, name)


def _param_name(raw: Any) -> str:
    return (raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)).rstrip("\x00")


def _param_read(f: MavlinkFace, link: Link, msg: Any) -> None:
    name = _param_name(msg.param_id)
    if msg.param_index >= 0 and msg.param_index < len(f.params.names):
        name = f.params.names[msg.param_index]
    if name in f.params.specs:
        _param_value(f, link, name)


def _param_set(f: MavlinkFace, link: Link, msg: Any) -> None:
    name = _param_name(msg.param_id)
    if name not in f.params.specs:
        f.statustext(4, f"unknown parameter {name}"[:50])
        return
    value = msg.param_value
    if f.params.specs[name].is_int and msg.param_type in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32):
        value = float(struct.unpack("<i", struct.pack("<f", value))[0])
    why = f.params.set(name, value)
    if why:
        f.statustext(4, why[:50])
    _param_value(f, link, name)     # echo the value in force, as PX4 does


def _ping(f: MavlinkFace, link: Link, msg: Any) -> None:
    if msg.target_system == 0:
        link.mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())


def _timesync(f: MavlinkFace, link: Link, msg: Any) -> None:
    if msg.tc1 == 0:
        link.mav.timesync_send(int(f.clock.t_s * 1e9) + 1, msg.ts1)


def _set_mode_msg(f: MavlinkFace, link: Link, msg: Any) -> None:
    mode = mode_from_custom(msg.custom_mode)
    if mode is not None:
        f.autopilot.request_mode(mode)


# ---- missions: none are stored or flown (plain waypoint missions are not supported) -------------------
def _mission_ack(link: Link, msg: Any, result: int) -> None:
    link.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0))


def _mission_list(f: MavlinkFace, link: Link, msg: Any) -> None:
    """A download: the (empty) list's count, as PX4 answers with no mission stored."""
    link.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0))


def _mission_upload(f: MavlinkFace, link: Link, msg: Any) -> None:
    """An upload (MISSION_COUNT) or a stray item: MISSION_ACK UNSUPPORTED at once, so the client stops."""
    if msg.get_type() == "MISSION_COUNT":
        f.statustext(M.MAV_SEVERITY_WARNING, "Missions not supported: fly OFFBOARD")
    _mission_ack(link, msg, M.MAV_MISSION_UNSUPPORTED)


def _mission_request(f: MavlinkFace, link: Link, msg: Any) -> None:
    """An item of the empty list: there is none with that sequence number."""
    _mission_ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE)


def _mission_clear(f: MavlinkFace, link: Link, msg: Any) -> None:
    _mission_ack(link, msg, M.MAV_MISSION_ACCEPTED)       # nothing was stored: cleared


HANDLERS: dict[str, Callable[[MavlinkFace, Link, Any], None]] = {
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command_int,
    "SET_POSITION_TARGET_LOCAL_NED": _position_target,
    "SET_ATTITUDE_TARGET": _attitude_target,
    "PARAM_REQUEST_LIST": _param_list,
    "PARAM_REQUEST_READ": _param_read,
    "PARAM_SET": _param_set,
    "PING": _ping,
    "TIMESYNC": _timesync,
    "SET_MODE": _set_mode_msg,
    "MISSION_REQUEST_LIST": _mission_list,
    "MISSION_COUNT": _mission_upload,
    "MISSION_ITEM": _mission_upload,
    "MISSION_ITEM_INT": _mission_upload,
    "MISSION_REQUEST": _mission_request,
    "MISSION_REQUEST_INT": _mission_request,
    "MISSION_CLEAR_ALL": _mission_clear,
}
