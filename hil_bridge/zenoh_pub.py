"""The bridge's Zenoh side: ground truth every step and the 3-D scanner's full range image.

Off unless configured ([zenoh] enabled = true); the session listens on a loopback TCP endpoint and
never scouts (companion.core.wire.zenoh_config).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.core.fields import Checked, bounded, checked
from companion.core.wire import RangeImage, encode_json, ground_truth_key, range_image_key, zenoh_config

if TYPE_CHECKING:      # PyBullet loads with the simulation, not with the config (a clean error first)
    from hil_bridge.body import RigidState


@dataclass(frozen=True, slots=True)
class ZenohConfig(Checked):
    WHERE = "zenoh"

    enabled: bool = False
    vehicle: str = checked("sim", lambda v: isinstance(v, str) and bool(v) and "/" not in v,
                           "must be a non-empty name without '/'")
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    ground_truth_every: int = bounded(1, 1, 1_000_000)       # publish ground truth every N physics steps


class ZenohPublisher:
    def __init__(self, cfg: ZenohConfig) -> None:
        import zenoh

        self.cfg = cfg.validate()
        self.session: Any = zenoh.open(zenoh_config(list(cfg.listen), list(cfg.connect)))
        self._gt: Any = self.session.declare_publisher(ground_truth_key(cfg.vehicle))
        # a range image is a planner's input: never dropped when the queue is full (Zenoh's default for a put),
        # the bridge waits instead; the ground-truth stream is telemetry and keeps the default
        # (typed loosely: zenoh's stubs say matching_status is a bool, it is a MatchingStatus)
        self._img: Any = self.session.declare_publisher(range_image_key(cfg.vehicle),
                                                   congestion_control=zenoh.CongestionControl.BLOCK,
                                                   reliability=zenoh.Reliability.RELIABLE)
        self._n = 0
        # ground truth is encoded only while someone subscribes (Zenoh would drop the put): in lockstep SITL nobody
        # does, and its JSON costs about 11 us a step; the flag follows Zenoh's matching status as it changes
        status: Any = self._gt.matching_status
        self._gt_matched = bool(status.matching)
        self._gt_listener: Any = self._gt.declare_matching_listener(self._on_gt_match)
        self.gt_skipped = 0               # steps whose ground truth had no subscriber

    def _on_gt_match(self, status: Any) -> None:
        self._gt_matched = bool(status.matching)

    def ground_truth(self, st: RigidState, rotor_speed: np.ndarray, mode: str, armed: bool, contact: str) -> None:
        self._n += 1
        if self._n % self.cfg.ground_truth_every:
            return
        if not self._gt_matched:
            self.gt_skipped += 1
            return
        self._gt.put(encode_json({"t_s": st.t_s, "pos_m": st.pos_m.tolist(), "vel_mps": st.vel_mps.tolist(),
                                  "quat": st.quat.tolist(), "rotor_speed_rad_s": rotor_speed.tolist(),
                                  "mode": mode, "armed": armed, "contact": contact}))

    def range_image(self, st: RigidState, ranges_m: np.ndarray, frame_quat: np.ndarray) -> None:
        """The image with the pose of the frame its rays were cast in (levelled scanner: yaw only)."""
        self._img.put(RangeImage(st.t_s, st.pos_m, frame_quat, np.where(ranges_m > 0, ranges_m, np.nan)).encode())

    def await_image_subscriber(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Wait, at most timeout_s (or until `stop` is set), until a subscriber matches the range-image
        publisher (Zenoh drops a put that none matches); whether one does."""
        if self._img.matching_status.matching:
            return True
        matched = threading.Event()
        listener: Any = self._img.declare_matching_listener(lambda status: matched.set() if status.matching else None)
        try:       # matched between the first look and the listener: the second look sees it
            end = time.monotonic() + timeout_s
            while not (matched.is_set() or self._img.matching_status.matching):
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                matched.wait(min(left, 0.05))       # in slices, so a stop is seen within 50 ms
            return True
        finally:
            listener.undeclare()

    def close(self) -> None:
        self.session.close()
