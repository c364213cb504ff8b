"""ROS 2 messages on Zenoh as rmw_zenoh carries them: key expressions, the attachment, and the depth camera's
messages (sensor_msgs/msg/Image, CameraInfo, PointCloud2) in CDR, serialised by the `rosbags` library (the
`ros2` extra; its Jazzy type store).

A ROS 2 node with RMW_IMPLEMENTATION=rmw_zenoh_cpp publishes a topic's messages on the key
`<domain_id>/<topic without its leading and trailing '/'>/<DDS type name>/<type hash>`, e.g.
`0/camera/camera/depth/image_rect_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31d...`: the DDS type name is
`<package>::msg::dds_::<Name>_`, the hash REP-2011's RIHS01 of the type's description. The payload is the
message in CDR with its 4-byte encapsulation header (little-endian), and every sample carries an attachment,
serialised with Zenoh's own serializer: the publisher's sequence number (int64), the source time (int64, ns
since the epoch) and its 16-byte GID. Subscribers here match any hash (`*`), so a driver built against another
ROS 2 release's type descriptions (Humble's rmw_zenoh sends no hash of its own) is still heard.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.core.camera import Intrinsics
from companion.core.extras import MissingExtra, install_hint
from companion.core.state import FloatArray

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
GID_BYTES = 16
MAX_DOMAIN_ID = 232                   # ROS 2's domain ids: 0-232 (DDS's port arithmetic; rmw_zenoh keeps them)
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")   # millimetres as uint16 (realsense-ros, depthai-ros), metres as float32


@functools.cache
def typestore() -> Any:
    """The rosbags type store of ROS 2 Jazzy's message types; MissingExtra names the `ros2` extra."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MissingExtra(f"ROS 2 messages need rosbags, not installed here: {install_hint('ros2')}") from None
    return get_typestore(Stores.ROS2_JAZZY)


def dds_type_name(msgtype: str) -> str:
    """`sensor_msgs/msg/Image` -> `sensor_msgs::msg::dds_::Image_`, the type name rmw_zenoh's keys carry."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash, as ROS 2 Jazzy and later compute it."""
    return str(typestore().hash_rihs01(msgtype))


def check_topic(topic: str) -> str | None:
    """Why `topic` is no ROS 2 topic name a key can carry (None: it is one): absolute or relative, its tokens
    letters, digits and underscores, none empty."""
    name = topic.strip("/")
    if not name:
        return "is empty"
    for tok in name.split("/"):
        if not tok or not all(c.isalnum() or c == "_" for c in tok) or tok[0].isdigit():
            return f"has the token {tok!r}: tokens are letters, digits and '_', not starting with a digit"
    return None


def topic_key(domain_id: int, topic: str, msgtype: str, hash_: str | None = None) -> str:
    """The key rmw_zenoh puts `topic`'s samples on; hash_ None: the type's own hash, "*": any."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash(msgtype) if hash_ is None else hash_}"


def attachment(sequence: int, source_ns: int, gid: bytes) -> bytes:
    """The attachment rmw_zenoh sends with a sample: sequence number, source time (ns), publisher GID."""
    from zenoh.ext import Int64, z_serialize

    if len(gid) != GID_BYTES:
        raise ValueError(f"a publisher's GID is {GID_BYTES} bytes, not {len(gid)}")
    return bytes(z_serialize((Int64(sequence), Int64(source_ns), bytes(gid))).to_bytes())


def read_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source time in ns, GID) from an rmw_zenoh attachment; ValueError when it is not one."""
    from zenoh import ZBytes
    from zenoh.ext import Int64, z_deserialize

    try:
        seq, ns, gid = z_deserialize(tuple[Int64, Int64, bytes], ZBytes(data))
    except Exception as e:  # zenoh raises its own ZDeserializeError
        raise ValueError(f"not an rmw_zenoh attachment: {e}") from None
    if len(gid) != GID_BYTES:
        raise ValueError(f"not an rmw_zenoh attachment: a GID of {len(gid)} bytes")
    return int(seq), int(ns), bytes(gid)


def _header(stamp_ns: int, frame_id: str) -> Any:
    t = typestore().types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)


def encode_depth_image(stamp_ns: int, frame_id: str, depth_mm: NDArray[np.uint16]) -> bytes:
    """A 16UC1 sensor_msgs/msg/Image (depth in millimetres, 0 no depth), little-endian, rows packed."""
    h, w = depth_mm.shape
    data = np.ascontiguousarray(depth_mm, dtype="<u2").view(np.uint8).ravel()
    msg = typestore().types[IMAGE](header=_header(stamp_ns, frame_id), height=h, width=w, encoding="16UC1",
                                   is_bigendian=0, step=2 * w, data=data)
    return bytes(typestore().serialize_cdr(msg, IMAGE))


def encode_camera_info(stamp_ns: int, frame_id: str, intr: Intrinsics) -> bytes:
    """sensor_msgs/msg/CameraInfo of a rectified camera: K, P from it, no distortion (plumb_bob, D zero)."""
    t = typestore().types
    fx, fy, cx, cy = intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px
    msg = t[CAMERA_INFO](header=_header(stamp_ns, frame_id), height=intr.height_px, width=intr.width_px,
                         distortion_model="plumb_bob", d=np.zeros(5), k=np.array(intr.k),
                         r=np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]),
                         p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
                         binning_x=0, binning_y=0,
                         roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                   do_rectify=False))
    return bytes(typestore().serialize_cdr(msg, CAMERA_INFO))


def encode_points(stamp_ns: int, frame_id: str, points_m: FloatArray) -> bytes:
    """An unordered sensor_msgs/msg/PointCloud2 (height 1) of float32 x, y, z, little-endian, dense."""
    t = typestore().types
    pf = t["sensor_msgs/msg/PointField"]
    fields = [pf(name=n, offset=4 * i, datatype=pf.FLOAT32, count=1) for i, n in enumerate("xyz")]
    data = np.ascontiguousarray(points_m, dtype="<f4").view(np.uint8).ravel()
    n = len(points_m)
    msg = t[POINT_CLOUD2](header=_header(stamp_ns, frame_id), height=1, width=n, fields=fields, is_bigendian=False,
                          point_step=12, row_step=12 * n, data=data, is_dense=True)
    return bytes(typestore().serialize_cdr(msg, POINT_CLOUD2))


@dataclass(frozen=True, slots=True)
class DepthFrame:
    """A depth image as the service reads it: its stamp (s, the publisher's clock), frame and depth in metres
    (height, width; 0 no depth)."""

    stamp_s: float
    frame_id: str
    depth_m: FloatArray


def _decode(data: bytes, msgtype: str) -> Any:
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except MissingExtra:
        raise
    except Exception as e:  # rosbags raises several kinds for a truncated or foreign payload
        raise ValueError(f"not a CDR {msgtype}: {str(e)[:120]}") from None


def decode_depth_image(data: bytes) -> DepthFrame:
    """A depth Image (16UC1 / mono16 in mm, 32FC1 in m; either byte order; rows padded to `step` or not);
    ValueError says what does not fit."""
    m = _decode(data, IMAGE)
    if m.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth image encoding {m.encoding!r} is not one of {', '.join(DEPTH_ENCODINGS)}")
    size = 4 if m.encoding == "32FC1" else 2
    h, w, step = int(m.height), int(m.width), int(m.step)
    if h == 0 or w == 0 or step < w * size or len(m.data) < step * h:
        raise ValueError(f"depth image of {w} x {h} ({m.encoding}, step {step}) has {len(m.data)} bytes")
    rows = np.asarray(m.data[: step * h], dtype=np.uint8).reshape(h, step)[:, : w * size]
    kind = ("f4" if size == 4 else "u2")
    px = np.ascontiguousarray(rows).view((">" if m.is_bigendian else "<") + kind).reshape(h, w)
    depth = px.astype(np.float64) if size == 4 else px.astype(np.float64) * 0.001
    stamp = int(m.header.stamp.sec) + int(m.header.stamp.nanosec) * 1e-9
    return DepthFrame(stamp, str(m.header.frame_id), depth)


def decode_camera_info(data: bytes) -> Intrinsics:
    """K and the image size of a CameraInfo; ValueError when they cannot deproject."""
    m = _decode(data, CAMERA_INFO)
    k = [float(v) for v in m.k]
    if len(k) != 9 or not all(math.isfinite(v) for v in k):
        raise ValueError(f"camera info K={k!r} must be 9 finite numbers")
    intr = Intrinsics(int(m.width), int(m.height), k[0], k[4], k[2], k[5])
    if not intr.valid():
        raise ValueError(f"camera info of {m.width} x {m.height} with K={k!r} cannot deproject")
    return intr
