"""The depth camera's frames on Zenoh as a ROS 2 node on rmw_zenoh publishes them (companion.core.ros2):
sensor_msgs/msg/Image (16UC1, mm) on `image_topic`, sensor_msgs/msg/CameraInfo on `info_topic` with every
frame (as realsense-ros does), and optionally the frame's points as sensor_msgs/msg/PointCloud2 (optical frame)
on `points_topic`; each sample with rmw_zenoh's attachment (sequence number, source time, the publisher's GID).

The samples go out on the bridge's own Zenoh session (hil_bridge.zenoh_pub: loopback endpoints, no scouting).
A ROS 2 Jazzy (or later) node with RMW_IMPLEMENTATION=rmw_zenoh_cpp whose session reaches the same Zenoh router
subscribes to the topics as they are and reads the messages unchanged.
"""

from __future__ import annotations

import hashlib
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.core import ros2
from companion.core.camera import deproject
from hil_bridge.depth import DepthConfig, DepthImage

if TYPE_CHECKING:
    from companion.core.camera import Intrinsics


class DepthPublisher:
    """One depth camera's three publishers on an open Zenoh session."""

    def __init__(self, session: Any, cfg: DepthConfig, intr: Intrinsics, vehicle: str) -> None:
        ros2.typestore()                  # the ros2 extra, named now if it is missing
        self.cfg, self.intr = cfg, intr
        d = cfg.domain_id
        self._keys = {"image": ros2.topic_key(d, cfg.image_topic, ros2.IMAGE),
                      "info": ros2.topic_key(d, cfg.info_topic, ros2.CAMERA_INFO)}
        if cfg.points_topic:
            self._keys["points"] = ros2.topic_key(d, cfg.points_topic, ros2.POINT_CLOUD2)
        self._pubs = {k: session.declare_publisher(key) for k, key in self._keys.items()}
        # a GID per publisher, stable for a vehicle and topic (rmw_zenoh's are random; any 16 bytes will do)
        self._gid = {k: hashlib.sha256(f"{vehicle}:{key}".encode()).digest()[: ros2.GID_BYTES]
                     for k, key in self._keys.items()}
        self._seq = 0
        self.sent = 0

    @property
    def keys(self) -> dict[str, str]:
        return dict(self._keys)

    def publish(self, img: DepthImage) -> None:
        """One frame: its CameraInfo, Image and (if configured) PointCloud2, all stamped alike."""
        c = self.cfg
        stamp_ns = time.time_ns() if c.stamp_clock == "system" else round(img.t_s * 1e9)
        self._seq += 1
        out = {"info": ros2.encode_camera_info(stamp_ns, c.frame_id, self.intr),
               "image": ros2.encode_depth_image(stamp_ns, c.frame_id, img.depth_mm)}
        if "points" in self._pubs:
            pts = deproject(img.depth_mm.astype(np.float64) * 0.001, self.intr, 1, c.min_range_m, c.max_range_m)
            out["points"] = ros2.encode_points(stamp_ns, c.frame_id, pts)
        now_ns = time.time_ns()
        for k in ("info", "image", "points"):
            if k in out:
                self._pubs[k].put(out[k], attachment=ros2.attachment(self._seq, now_ns, self._gid[k]))
        self.sent += 1

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
