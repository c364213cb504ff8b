"""Fusion: what the service knows of the vehicle: the latest state messages, each with its receive time,
converted once to ENU at this boundary, and the range messages that arrived, stored for the tick.
`fuse(t)` is what one tick sees of it: the stored range messages folded into the obstacle tracker, then the
snapshot (the state with its attitude, and how old state and range are).

Message handling is a table by type; a handler only stores what arrived (`handle` says when that was a new
state: the service ticks on it). Values that are non-finite or out of range are dropped and counted per
message type (`dropped`), never passed on.

Sources: everything is read from the autopilot's system/component; range messages (RANGE_TYPES) also
from the configured sensor sources (a depth camera or lidar driver on the companion sends from its
own component); every other frame is counted in `ignored_source` and otherwise ignored. A frame whose
message id this dialect does not know (PX4 streams some of its own) is still the autopilot's when its
header says so (companion.mavlink.frames.unknown_header reads the header pymavlink leaves unparsed): it
counts as the autopilot heard and in `unknown_ids`, not as a foreign source.

Range messages that come before the first position (every flight starts so: the scans stream before
the state does) have nowhere to be placed from: they are counted in `waiting` and said at DEBUG, not
reported as dropped input.

Range messages are stored as they arrive (`pending`, bounded: a flood drops the oldest, counted in
`dropped`), each with the service clock's time and the vehicle's pose then, and folded in by the tick,
oldest first, as they would have been on arrival (companion.service.ranges). Range frames: readings from
one source that arrive together (ArduPilot's eight proximity sectors back to back; a 3-D scan's
OBSTACLE_DISTANCE_3D points) are one frame (companion.service.inbox.Bursts): each message folds the frame so
far into the tracker in place of its previous fold (Tracker.update's frame), so the tracker holds the frame
as far as it has come, folded once, and so does a tick between two of its messages. A sector's reading is
the arc it covers (perception.points.distance_sensor_arc), clustered as a scan. Every source's latest points
are in `points` (scan, sector, 3d, range_image, depth_image): the GNN's input.

Attitude: each attitude message is turned into roll, pitch and yaw once, on arrival; a tick reads them.

Freshness: `autopilot_t` is when the autopilot was last heard (any CRC-valid frame of its own, not
HEARTBEAT alone); `resumed_t` when it was heard again after a silence of `outage_s` or more.
`range_t` is when range data last said something: an obstacle, "nothing seen" (a reading at or
beyond the sensor's maximum), or, where the dialect reports proximity in SYS_STATUS (ArduPilot), a
proximity sensor that is present, enabled and healthy: ArduPilot sends no DISTANCE_SENSOR at all
while none of its sectors has a return, so a healthy sensor with nothing to report means clear.
No proximity bit, or an unhealthy one, means no sensor: range_t ages and the service holds.

Range images (Zenoh) come on another transport than the MAVLink stream, so when one arrives says
nothing about which tick it belongs to. In lockstep they wait in an `ImageInbox` (filled on Zenoh's
thread) and are stored where the MAVLink stream says the scan was taken: at the OBSTACLE_DISTANCE
the simulator sends from the same scan (the same stamp), each with its own stamp as its time. That
scan's MAVLink frames always reach the service before the next state it answers, so every tick sees the
images taken before its state and none after, however late Zenoh delivers them. Elsewhere an image is
stored on arrival, on the service's clock.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core import frames
from companion.core.messages import (
    Attitude,
    AttitudeQuaternion,
    CommandAck,
    ExtendedSysState,
    Heartbeat,
    LocalPositionNed,
    ParamValue,
    Position,
    StatusText,
    SysStatus,
)
from companion.core.ros2 import DepthFrame
from companion.core.state import FloatArray, VehicleState
from companion.core.wire import RangeImage
from companion.mavlink.dialect import ARMED, PROXIMITY, Dialect, dialect_for
from companion.mavlink.frames import unknown_header
from companion.mavlink.link import RANGE_TYPES
from companion.perception.tracker import Tracker
from companion.service.depth import DepthInput, store_depth
from companion.service.inbox import MAX_PENDING, Arrival, Bursts, ImageInbox, PeerMask, counted
from companion.service.ranges import RANGE_HANDLERS, fold_arrived, store_image

MAX_SPEED_MPS = 100.0              # a multirotor reporting more is reporting garbage
MAX_ACKS_KEPT = 64                 # commands whose last ACK is kept (the service sends a handful)
MAX_FOREIGN_KEPT = 16              # foreign (system, component) pairs remembered for the log; the count is exact
MAX_UNKNOWN_KEPT = 16              # unknown message ids counted one by one; `unknown_frames` counts them all
log = logging.getLogger("companion")


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What one tick sees: the service clock's time, the vehicle state (ENU, attitude included) and when
    range data last said something (service clock)."""

    t_s: float
    state: VehicleState
    range_t: float

    @property
    def state_age_s(self) -> float:
        return self.t_s - self.state.t_s

    @property
    def range_age_s(self) -> float:
        return self.t_s - self.range_t


@dataclass
class VehicleView:
    autopilot_system: int
    autopilot_component: int
    tracker: Tracker
    clock: Callable[[], float]
    dialect: Dialect | None = None
    custom_mode: int = -1
    armed: bool = False
    landed_state: int = 0
    heartbeat_t: float = -math.inf
    sensor_sources: frozenset[tuple[int, int]] = frozenset()   # (system, component) also sending range data
    outage_s: float = 1.5             # an autopilot silence this long is a link outage (resumed_t)
    autopilot_t: float = -math.inf    # any frame of the autopilot's
    resumed_t: float = -math.inf      # the autopilot heard again after an outage
    home_m: FloatArray | None = None  # HOME_POSITION's local position, ENU
    arm_z_m: float | None = None      # height when armed on the ground (home height without HOME_POSITION)
    proximity_t: float = -math.inf    # the last SYS_STATUS with a healthy proximity sensor
    params: dict[str, float] = field(default_factory=dict)      # the dialect's parameters read so far
    ack_count: Counter[int] = field(default_factory=Counter)    # COMMAND_ACKs per command (a new one arrived?)
    foreign_sources: set[tuple[int, int]] = field(default_factory=set)
    pos_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    vel_mps: FloatArray = field(default_factory=lambda: np.zeros(3))
    quat: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    roll_rad: float = 0.0             # ENU/FLU Euler angles of `quat`, set with it
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    state_t: float = -math.inf
    state_ms: int = 0
    sim_ms: int = 0                   # newest vehicle time seen on any timestamped message (lockstep clock)
    range_t: float = -math.inf
    height_agl_m: float | None = None
    overhead_m: float | None = None    # an upward rangefinder's clearance (not fed to the tracker)
    received: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    ignored_source: int = 0
    unknown_ids: Counter[int] = field(default_factory=Counter)   # the autopilot's frames by unknown message id
    unknown_frames: int = 0           # all of them (unknown_ids keeps MAX_UNKNOWN_KEPT ids)
    waiting: Counter[str] = field(default_factory=Counter)       # range messages before the first position
    texts: list[str] = field(default_factory=list)
    acks: dict[int, int] = field(default_factory=dict)
    on_first_heartbeat: Callable[[], None] | None = None    # the autopilot heard for the first time
    points: dict[str, tuple[FloatArray, float]] = field(default_factory=dict)   # raw returns per source
    # a fleet: where its other vehicles are at a time, for dropping the returns off them (companion.service.peers:
    # those are planned around from their own messages); None keeps every return
    peers_at: Callable[[float], PeerMask | None] | None = None
    # lockstep: range images wait here for the scan they were taken with (see the module's docstring)
    images: ImageInbox | None = None
    # a depth camera ([perception.depth] enabled): its intrinsics and the poses its frames are placed with
    depth: DepthInput | None = None
    bursts: Bursts = field(default_factory=Bursts)     # the range frames now arriving (module's docstring)
    # range messages stored for the tick, oldest first (module's docstring); bounded: a flood drops the oldest
    pending: deque[Arrival] = field(default_factory=lambda: deque(maxlen=MAX_PENDING))

    def sensed_points(self, t_s: float, max_age_s: float) -> FloatArray:
        """World points (K, 3) of every source's latest scan no older than max_age_s (the GNN's input)."""
        fresh = [p for p, seen in self.points.values() if t_s - seen <= max_age_s]
        return np.concatenate(fresh) if fresh else np.zeros((0, 3))

    def handle(self, msg: Any) -> bool:
        """Store what msg says; True when it was a new vehicle state (the tick runs on those)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.get_type()
        unknown = mtype.startswith("UNKNOWN_") or mtype == "BAD_DATA"
        head = unknown_header(msg) if unknown else None
        if head is not None:              # a frame of an id pymavlink does not know: its header says whose
            src = head[:2]
        autopilot = src == (self.autopilot_system, self.autopilot_component)
        if not autopilot and not (mtype in RANGE_TYPES and src in self.sensor_sources):
            self.ignored_source += 1
            if len(self.foreign_sources) < MAX_FOREIGN_KEPT:
                self.foreign_sources.add(src)
            return False
        fn = _HANDLERS.get(mtype)
        if autopilot:                     # a sensor's own clock is not the vehicle's (lockstep) clock
            stamp = getattr(msg, "time_boot_ms", None)
            if stamp is None and mtype == "OBSTACLE_DISTANCE":
                stamp = msg.time_usec // 1000
            if isinstance(stamp, int) and (self.sim_ms == 0 or 0 <= stamp - self.sim_ms < 600_000):
                self.sim_ms = stamp       # time only moves forward, and never jumps by more than 10 min
            if mtype == "OBSTACLE_DISTANCE" and self.images is not None and isinstance(msg.time_usec, int):
                for img in self.images.take(msg.time_usec / 1e6):   # the images taken with this scan
                    self.range_image(img, int(img.t_s * 1000.0) / 1000.0)
            t = self.clock()              # before the handler: the tick on a state message sees a live link
            if t - self.autopilot_t >= self.outage_s and math.isfinite(self.autopilot_t):
                self.resumed_t = t
            self.autopilot_t = t
        if fn is None:
            if head is not None:
                self._unknown(head[2])
            return False
        self.received[mtype] += 1
        return counted(self.dropped, mtype, fn, self, msg) and fn is _local_position

    def _unknown(self, msg_id: int) -> None:
        """The autopilot sent a message id this dialect does not know: it was heard (handle), and it is
        counted here (its first frame said at DEBUG), never as a foreign source."""
        self.unknown_frames += 1
        if msg_id in self.unknown_ids or len(self.unknown_ids) < MAX_UNKNOWN_KEPT:
            if not self.unknown_ids[msg_id]:
                log.debug("the autopilot sends message id %d, which the dialect does not know: counted, not read",
                          msg_id)
            self.unknown_ids[msg_id] += 1

    def depth_image(self, frame: DepthFrame) -> None:
        """A depth camera's frame (Zenoh), checked and stored for the tick, which places it with the pose at its
        stamp: companion.service.depth."""
        if self.depth is not None:
            store_depth(self, self.depth, frame)

    def range_image(self, img: RangeImage, t_s: float | None = None) -> None:
        """A dense range image (Zenoh), seen at t_s (default: now on the service's clock), stored for the tick:
        companion.service.ranges.store_image."""
        store_image(self, img, t_s)

    def home_z_m(self) -> float:
        """Home's height in the local frame (both autopilots take off relative to home, whose local z varies):
        where the vehicle armed on the ground, else where it stands on the ground now, else HOME_POSITION's,
        else the local origin's. The estimate's own height on the ground comes first: PX4's HOME_POSITION z
        was seen a metre off the ground's local height in SITL, and wandering in flight."""
        if self.arm_z_m is not None:
            return self.arm_z_m
        if self.landed_state == M.MAV_LANDED_STATE_ON_GROUND and math.isfinite(self.state_t):
            return float(self.pos_m[2])
        if self.home_m is not None:
            return float(self.home_m[2])
        return 0.0

    def state(self) -> VehicleState:
        return VehicleState(self.pos_m.copy(), self.vel_mps.copy(), self.yaw_rad, self.state_t, self.roll_rad,
                            self.pitch_rad)

    def fuse(self, t_s: float) -> Snapshot:
        """What the tick at t_s sees: the range messages stored since the last tick folded into the tracker,
        in the order they arrived, each placed and stamped as it arrived (companion.service.ranges), then the
        snapshot."""
        fold_arrived(self)
        return self.snapshot(t_s)

    def snapshot(self, t_s: float) -> Snapshot:
        """The view as the tick at t_s sees it (copies: later messages do not change it)."""
        return Snapshot(t_s, self.state(), self.range_t)

    @property
    def offboard(self) -> bool:
        return self.dialect is not None and self.custom_mode == self.dialect.offboard_mode


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _heartbeat(v: VehicleView, m: Heartbeat) -> bool:
    d = dialect_for(m.autopilot)
    if d is None:
        return False
    v.dialect = d
    v.custom_mode = int(m.custom_mode)
    armed = bool(m.base_mode & ARMED)
    if armed and not v.armed:             # armed on the ground: that height is home's
        on_ground = v.landed_state == M.MAV_LANDED_STATE_ON_GROUND and math.isfinite(v.state_t)
        v.arm_z_m = float(v.pos_m[2]) if on_ground else None
    v.armed = armed
    first = not math.isfinite(v.heartbeat_t)
    v.heartbeat_t = v.clock()
    if first and v.on_first_heartbeat is not None:
        v.on_first_heartbeat()
    return True


def _sys_status(v: VehicleView, m: SysStatus) -> bool:
    d = v.dialect
    working = m.onboard_control_sensors_present & m.onboard_control_sensors_enabled \
        & m.onboard_control_sensors_health
    if d is not None and d.proximity_in_sys_status and working & PROXIMITY:
        v.proximity_t = v.range_t = v.clock()    # healthy and sending nothing: nothing within its range
    return True


def _home_position(v: VehicleView, m: Position) -> bool:
    if not _finite(m.x, m.y, m.z) or max(abs(m.x), abs(m.y), abs(m.z)) > 1e5:
        return False
    v.home_m = frames.ned_to_enu(np.array([m.x, m.y, m.z]))
    return True


def _param_value(v: VehicleView, m: ParamValue) -> bool:
    name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
    name = name.rstrip("\x00")
    if v.dialect is None or name not in v.dialect.params:
        return True                       # someone else's parameter: not ours to keep
    if not math.isfinite(m.param_value):
        return False
    v.params[name] = float(m.param_value)
    return True


def _local_position(v: VehicleView, m: LocalPositionNed) -> bool:
    if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz) or max(abs(m.x), abs(m.y), abs(m.z)) > 1e5 \
            or max(abs(m.vx), abs(m.vy), abs(m.vz)) > MAX_SPEED_MPS:
        return False
    v.pos_m = np.array(frames.ned_to_enu_xyz(m.x, m.y, m.z), dtype=np.float64)     # scalars: every state
    v.vel_mps = np.array(frames.ned_to_enu_xyz(m.vx, m.vy, m.vz), dtype=np.float64)
    v.state_ms = int(m.time_boot_ms)
    v.state_t = v.clock()
    if v.depth is not None:
        v.depth.poses.add(v.state_t, v.pos_m, v.quat)
    return True


def _attitude_q(v: VehicleView, m: AttitudeQuaternion) -> bool:
    """Scalar math (it runs for every state the autopilot streams, 50 Hz and up)."""
    w, x, y, z = float(m.q1), float(m.q2), float(m.q3), float(m.q4)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or abs(n - 1.0) > 0.1:
        return False
    q = frames.quat_ned_frd_to_enu_flu_scalar(w / n, x / n, y / n, z / n)
    v.quat = np.array(q)
    v.roll_rad, v.pitch_rad, v.yaw_rad = frames.quat_to_euler(q)
    return True


def _attitude(v: VehicleView, m: Attitude) -> bool:
    if not _finite(m.roll, m.pitch, m.yaw):
        return False
    if v.received["ATTITUDE_QUATERNION"] == 0:       # the quaternion wins when both stream
        v.quat = frames.quat_ned_frd_to_enu_flu(frames.euler_to_quat(m.roll, m.pitch, m.yaw))
        v.roll_rad, v.pitch_rad, _ = frames.quat_to_euler(v.quat)
        v.yaw_rad = frames.yaw_ned_to_enu(m.yaw)        # the message's own yaw, not the quaternion's
    return True


def _extended(v: VehicleView, m: ExtendedSysState) -> bool:
    v.landed_state = int(m.landed_state)
    return True


def _statustext(v: VehicleView, m: StatusText) -> bool:
    text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
    v.texts.append(text.rstrip("\x00"))
    del v.texts[:-50]
    return True


def _ack(v: VehicleView, m: CommandAck) -> bool:
    cmd = int(m.command)
    if cmd not in v.acks and len(v.acks) >= MAX_ACKS_KEPT:    # bounded whatever arrives: the oldest goes
        oldest = next(iter(v.acks))
        del v.acks[oldest], v.ack_count[oldest]
    v.acks[cmd] = int(m.result)
    v.ack_count[cmd] += 1
    return True


# dispatched by type name: each handler gets the message its view describes
_HANDLERS: dict[str, Callable[[VehicleView, Any], bool]] = {
    "HEARTBEAT": _heartbeat, "LOCAL_POSITION_NED": _local_position, "ATTITUDE_QUATERNION": _attitude_q,
    "ATTITUDE": _attitude, "EXTENDED_SYS_STATE": _extended, "STATUSTEXT": _statustext,
    "COMMAND_ACK": _ack, "SYS_STATUS": _sys_status, "HOME_POSITION": _home_position, "PARAM_VALUE": _param_value,
    **RANGE_HANDLERS,
}
# what `received` can count: the handled message types and the Zenoh range image (bounded whatever arrives)
COUNTED_TYPES = frozenset(_HANDLERS) | {"range_image", "depth_image"}
