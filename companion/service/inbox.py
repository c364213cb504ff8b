"""Range input on its way into the tracker: the range messages stored as they arrive for the tick to fold in
(`Arrival`), range images from Zenoh's thread, handed to the tick's thread by stamp (lockstep SITL), and the
range readings that arrive together, gathered into one frame (Bursts).

A range message is stored with what places it (`Arrival`: the service clock's time and the vehicle's pose
when it arrived, and a fleet's peers as they were then), so that folding it in at the tick gives the tracker
it would have had folded in on arrival; the tick folds everything stored, oldest first.

Zenoh and the MAVLink stream are two transports, so when an image arrives says nothing about which tick it
belongs to; fusion (companion.service.fusion) stores each one at the scan the MAVLink stream says it came
with, and the peers' states (companion.service.peers) are matched to ticks by stamp the same way.

A burst: ArduPilot's proximity library sends its boundary as eight DISTANCE_SENSOR messages, one per
45-degree sector, back to back about a millisecond apart; a 3-D scanner sends one OBSTACLE_DISTANCE_3D per
point. Each such set is one frame: the readings of one kind from one source within BURST_S of its first
(companion.perception.tracker: below the tracker's velocity interval, so that no velocity is ever measured
within one frame). A frame holds the latest reading per key (a sector's sensor and orientation, a point's
obstacle id), those of the frame before standing for keys not read again yet (for at most CARRY_S), so an
eight-sector frame is whole however its messages come: a tick between two of them, or a burst cut short
(ArduPilot stops one when the link has no room), still sees every sector. "Nothing seen" is a reading too.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from companion.core.messages import DistanceSensor, ObstacleDistance, ObstacleDistance3d
from companion.core.ros2 import DepthFrame
from companion.core.state import FloatArray
from companion.core.wire import RangeImage
from companion.perception.tracker import BURST_S

if TYPE_CHECKING:
    from companion.service.fusion import VehicleView

log = logging.getLogger("companion")

IMAGE_WAIT_S = 1.0                 # lockstep: how long a scan waits (wall time) for its range image on Zenoh
MAX_IMAGES_KEPT = 64               # lockstep: range images waiting for their scan (the oldest go first)
STAMP_SLACK_S = 5e-4               # a range image's stamp (simulated seconds) against its scan's (whole us/ms)
CARRY_S = 0.25                     # a frame's readings stand in the next frame if it begins within this
MAX_PENDING = 1024                 # range messages stored for the tick at most (a flood: the oldest go first)
BACKLOG = "range_backlog"          # `dropped`'s count of stored range messages a flood pushed out unfolded



@dataclass(frozen=True, slots=True)
class DepthTaken:
    """A depth camera's frame as stored for the tick, with when it was taken on the service's clock."""

    frame: DepthFrame
    taken_s: float


RangeInput = ObstacleDistance | DistanceSensor | ObstacleDistance3d | RangeImage | DepthTaken


@dataclass(frozen=True, slots=True)
class PeerMask:
    """A fleet's fresh peers at one moment: their positions (P, 3) and how near a range return must be to be
    one (P,), m: a return within that of a peer horizontally, and as much + 0.5 m vertically, is the peer."""

    pos_m: FloatArray
    reach_m: FloatArray

    def keep(self, points_m: FloatArray) -> NDArray[np.bool_]:
        """Which of the returns (K, 3) are not on a peer: (K,) bool (True: keep it)."""
        gap = points_m[:, None, :] - self.pos_m[None, :, :]                 # (K, P, 3)
        reach = self.reach_m[None, :]
        on = (np.hypot(gap[..., 0], gap[..., 1]) <= reach) & (np.abs(gap[..., 2]) <= reach + 0.5)
        keep: NDArray[np.bool_] = np.ones(len(points_m), dtype=bool)
        keep &= ~on.any(axis=1)
        return keep


@dataclass(frozen=True, slots=True)
class Arrival:
    """A range message (or a range image) as it arrived, stored for the tick to fold in: its kind (scan,
    sector, 3d, range_image: the view's `points` keys), what it said, when (the service's clock), and the
    pose that places it: the vehicle's position (3,), ENU heading and ENU/FLU attitude (4,) then (a range image
    carries its own). `peers`: which returns are not on a fleet's peer, as the peers were then (None: all)."""

    kind: str
    msg: RangeInput
    t_s: float
    pos_m: FloatArray
    yaw_rad: float
    quat: FloatArray
    peers: PeerMask | None = None


def counted(dropped: Counter[str], mtype: str, fn: Callable[..., bool], *args: Any) -> bool:
    """fn(*args), a handler or a fold; False (bad input, never an exception out of the tick) counted in
    `dropped[mtype]`."""
    try:
        ok = fn(*args)
    except (ValueError, TypeError, OverflowError):
        ok = False
    if not ok:
        dropped[mtype] += 1
    return ok


def store(v: VehicleView, kind: str, msg: RangeInput, t: float) -> None:
    """Keep what arrived at t for the tick, with the pose that places it and a fleet's peers as they are now
    (the view replaces its pose arrays on each message, never writes into them, so they are kept as they are)."""
    peers = None if v.peers_at is None else v.peers_at(t)
    q = v.pending
    if len(q) == q.maxlen:                # full: appending drops the oldest, unfolded
        v.dropped[BACKLOG] += 1
        if v.dropped[BACKLOG] == 1:
            log.warning("range messages arrive faster than the tick folds them in: the oldest of %d stored "
                        "dropped (counted in dropped[%r])", q.maxlen, BACKLOG)
    q.append(Arrival(kind, msg, t, v.pos_m, v.yaw_rad, v.quat, peers))


class ImageInbox:
    """Range images from Zenoh's thread, handed to the tick's thread by stamp (lockstep).

    `take(upto_s)` returns, oldest first, every image stamped at or before upto_s, first waiting (at most
    `wait_s` of wall time) for one stamped upto_s or later: one Zenoh session delivers them in order, so by
    then every earlier one is in. The first scan waits too (the bridge takes no step before its image
    publisher has a subscriber: hil_bridge.bridge.Bridge.run), so whether the first image beat its scan
    changes nothing. Should none come in time (the publisher went away, or never publishes images), no
    later scan waits until an image arrives again."""

    def __init__(self, wait_s: float = IMAGE_WAIT_S, keep: int = MAX_IMAGES_KEPT) -> None:
        self.wait_s = wait_s
        self._cond = threading.Condition()
        self._images: deque[RangeImage] = deque(maxlen=keep)
        self.newest_s = -math.inf
        self.arrived = 0                  # images put, ever
        self.waits = 0                    # scans that waited for their image (Zenoh behind the MAVLink stream)
        self.late = 0                     # scans whose image did not come within wait_s
        self.waiting = False              # a scan waits now (tests: put from another thread while it does)
        self._stalled = False

    def put(self, img: RangeImage) -> None:
        with self._cond:
            self._images.append(img)
            self.newest_s = max(self.newest_s, img.t_s)
            self.arrived += 1
            self._stalled = False
            self._cond.notify_all()

    def take(self, upto_s: float) -> list[RangeImage]:
        with self._cond:
            if not self._stalled and self.newest_s < upto_s - STAMP_SLACK_S:
                self.waits += 1
                self.waiting = True
                try:
                    if not self._cond.wait_for(lambda: self.newest_s >= upto_s - STAMP_SLACK_S, self.wait_s):
                        self.late += 1
                        self._stalled = True
                finally:
                    self.waiting = False
            out: list[RangeImage] = []
            while self._images and self._images[0].t_s <= upto_s + STAMP_SLACK_S:
                out.append(self._images.popleft())
            return out


Readings = dict[tuple[int, int], tuple[FloatArray, FloatArray]]


@dataclass
class Burst:
    """Range readings of one kind from one source that arrive together: one frame for the tracker (its id
    `ident`, Tracker.update's frame), begun at start_s; the latest points (K, 3) and their half-widths (K,)
    per key (none: nothing seen), this frame's in `readings`, the frame before's in `before`."""

    ident: int
    start_s: float
    readings: Readings = field(default_factory=dict)
    before: Readings = field(default_factory=dict)

    def sees(self, key: tuple[int, int]) -> bool:
        """Whether the reading that stands for key (this frame's, else the frame before's) saw anything."""
        got = self.readings.get(key, self.before.get(key))
        return got is not None and len(got[0]) > 0

    def points(self) -> tuple[FloatArray, FloatArray]:
        """The standing readings' points and half-widths, in key order (sectors clockwise by orientation, so
        that neighbouring sectors' arcs follow on and cluster as one scan)."""
        merged = {**self.before, **self.readings}
        parts = [merged[k] for k in sorted(merged) if len(merged[k][0])]
        if not parts:
            return np.zeros((0, 3)), np.zeros(0)
        return np.concatenate([p for p, _ in parts]), np.concatenate([f for _, f in parts])


@dataclass
class Bursts:
    """The frame now arriving for each kind of reading and source (bounded: the kinds fusion has, times
    the sources it reads range data from), and the last frame id given."""

    now: dict[tuple[str, int, int], Burst] = field(default_factory=dict)
    last_ident: int = 0

    def frame(self, kind: str, src: tuple[int, int], t_s: float) -> Burst:
        """The frame a reading of `kind` from src at t_s belongs to: the one arriving from there, or a new
        one when that began BURST_S or more before t_s (or after it: a clock that went back)."""
        key = (kind, *src)
        b = self.now.get(key)
        if b is None or not 0 <= t_s - b.start_s < BURST_S:
            self.last_ident += 1
            carry = b is not None and 0 <= t_s - b.start_s <= CARRY_S
            b = self.now[key] = Burst(self.last_ident, t_s, before=b.readings if b is not None and carry else {})
        return b
