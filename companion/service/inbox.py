"""Range images from Zenoh's thread, handed to the tick's thread by stamp (lockstep SITL).

Zenoh and the MAVLink stream are two transports, so when an image arrives says nothing about which tick it
belongs to; fusion (companion.service.fusion) folds each one in at the scan the MAVLink stream says it came
with, and the peers' states (companion.service.peers) are matched to ticks by stamp the same way.
"""

from __future__ import annotations

import math
import threading
from collections import deque

from companion.core.wire import RangeImage

IMAGE_WAIT_S = 1.0                 # lockstep: how long a scan waits (wall time) for its range image on Zenoh
MAX_IMAGES_KEPT = 64               # lockstep: range images waiting for their scan (the oldest go first)
STAMP_SLACK_S = 5e-4               # a range image's stamp (simulated seconds) against its scan's (whole us/ms)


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
