"""ROS 2 interop: the depth camera's messages against an independent ROS 2 message library (mcap-ros2-support's
CDR serializer, from the message definitions written out here), on the keys and with the attachment rmw_zenoh
uses. Encoded by that library and published on Zenoh as a ROS 2 node on rmw_zenoh would publish it, a depth
image is read by the service, and its obstacle lands in the tracker where the camera saw it; the bridge's own
frames decode with that library."""

from __future__ import annotations

import asyncio
import math
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.core import ros2
from companion.core.camera import Intrinsics
from companion.core.errors import ConfigError
from companion.core.wire import zenoh_config
from companion.mavlink.fake import FakeLink
from companion.service import Service
from tests.bridge_helpers import free_tcp_port

SEP = "\n" + "=" * 80 + "\n"
HEADER = ("MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id" + SEP +
          "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
IMAGE_DEF = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
             "uint8[] data" + SEP + HEADER)
INFO_DEF = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
            "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi" + SEP + HEADER +
            SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
            "bool do_rectify\n")
CLOUD_DEF = ("std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
             "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense" + SEP + HEADER + SEP +
             "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 FLOAT32=7\nstring name\nuint32 offset\nuint8 datatype\n"
             "uint32 count\n")
IMAGE, INFO, CLOUD = "sensor_msgs/Image", "sensor_msgs/CameraInfo", "sensor_msgs/PointCloud2"
# REP-2011 type hashes of ROS 2 Jazzy, as rmw_zenoh puts them in its keys (the published golden values)
JAZZY_IMAGE = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
JAZZY_INFO = "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
CAM = Intrinsics.from_fov(848, 480, 87.0, 58.0).decimated(8)


def _enc(name: str, schema: str) -> Any:
    return serialize_dynamic(name, schema)[name]


def _dec(name: str, schema: str) -> Any:
    return generate_dynamic(name, schema)[name]


def _header(stamp_ns: int, frame: str = "camera_depth_optical_frame") -> dict[str, Any]:
    return {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frame}


def _their_image(stamp_ns: int, depth_mm: np.ndarray, pad: int = 0) -> bytes:
    h, w = depth_mm.shape
    rows = np.zeros((h, 2 * w + pad), dtype=np.uint8)
    rows[:, : 2 * w] = depth_mm.astype("<u2").view(np.uint8).reshape(h, 2 * w)
    return bytes(_enc(IMAGE, IMAGE_DEF)({"header": _header(stamp_ns), "height": h, "width": w, "encoding": "16UC1",
                                          "is_bigendian": 0, "step": 2 * w + pad, "data": rows.tobytes()}))


def _their_info(stamp_ns: int, intr: Intrinsics) -> bytes:
    fx, fy, cx, cy = intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px
    return bytes(_enc(INFO, INFO_DEF)({
        "header": _header(stamp_ns), "height": intr.height_px, "width": intr.width_px, "distortion_model": "plumb_bob",
        "d": [0.0] * 5, "k": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
        "p": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))


def _their_attachment(seq: int, ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment as its C++ serializer lays it out: int64 LE, int64 LE, the GID's length (one byte of
    LEB128 for 16) and its bytes."""
    return struct.pack("<qqB", seq, ns, len(gid)) + gid


def test_our_messages_decode_with_the_independent_library_and_theirs_with_ours() -> None:
    depth = (np.arange(60 * 106).reshape(60, 106) % 9000).astype(np.uint16)
    stamp = 1_700_000_000_250_000_000
    img = _dec(IMAGE, IMAGE_DEF)(ros2.encode_depth_image(stamp, "cam", depth))
    assert (img.height, img.width, img.encoding, img.step, img.is_bigendian) == (60, 106, "16UC1", 212, 0)
    assert (img.header.stamp.sec, img.header.stamp.nanosec, img.header.frame_id) == (1_700_000_000, 250_000_000, "cam")
    assert np.array_equal(np.frombuffer(bytes(img.data), "<u2").reshape(60, 106), depth)
    info = _dec(INFO, INFO_DEF)(ros2.encode_camera_info(stamp, "cam", CAM))
    assert list(info.k) == list(CAM.k) and (info.width, info.height) == (106, 60)
    assert list(info.p) == [CAM.fx_px, 0, CAM.cx_px, 0, 0, CAM.fy_px, CAM.cy_px, 0, 0, 0, 1, 0]
    pts = np.array([[0.5, -0.25, 2.0], [1.0, 0.0, 3.5]])
    cloud = _dec(CLOUD, CLOUD_DEF)(ros2.encode_points(stamp, "cam", pts))
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [("x", 0, 7, 1), ("y", 4, 7, 1),
                                                                                ("z", 8, 7, 1)]
    assert np.allclose(np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3), pts)
    # theirs, with rows padded past the pixels (a driver may align them), read by ours
    frame = ros2.decode_depth_image(_their_image(stamp, depth, pad=6))
    assert frame.stamp_s == pytest.approx(1_700_000_000.25) and np.allclose(frame.depth_m, depth * 0.001)
    assert ros2.decode_camera_info(_their_info(stamp, CAM)) == CAM


def test_keys_and_attachment_are_rmw_zenohs() -> None:
    assert ros2.topic_key(0, "/camera/camera/depth/image_rect_raw", ros2.IMAGE) == \
        f"0/camera/camera/depth/image_rect_raw/sensor_msgs::msg::dds_::Image_/{JAZZY_IMAGE}"
    assert ros2.topic_key(7, "camera/depth/camera_info/", ros2.CAMERA_INFO) == \
        f"7/camera/depth/camera_info/sensor_msgs::msg::dds_::CameraInfo_/{JAZZY_INFO}"
    gid = bytes(range(16))
    assert ros2.attachment(42, 1_700_000_000_000_000_123, gid) == _their_attachment(42, 1_700_000_000_000_000_123, gid)
    assert ros2.read_attachment(_their_attachment(3, 99, gid)) == (3, 99, gid)
    with pytest.raises(ValueError, match="not an rmw_zenoh attachment"):
        ros2.read_attachment(b"\x01\x02")


def test_depth_section_is_checked_and_needs_telemetry(tmp_path: Path) -> None:
    toml = tmp_path / "c.toml"
    for text, needle in (("[perception.depth]\nenabled = true\n", "needs telemetry.enabled = true"),
                         ("[perception.depth]\nmax_age_s = 0\n", "perception.depth.max_age_s=0.0"),
                         ("[perception.depth]\nimage_topic = 'a//b'\n", "perception.depth.image_topic='a//b'"),
                         ("[perception.depth]\nstamp_clock = 'gps'\n", "perception.depth.stamp_clock='gps'"),
                         ("[perception.depth]\nmount = [0, 0, 0]\n", "unknown field")):
        toml.write_text(text)
        with pytest.raises(ConfigError, match=needle.replace("[", r"\[")):
            load_service_config(toml)
    toml.write_text("[telemetry]\nenabled = true\n[perception]\ngap_m = 0.4\n[perception.depth]\nenabled = true\n"
                    "mount_rpy_deg = [0, 15, 0]\nmax_pixels = 2000\n")
    cfg = load_service_config(toml)
    assert cfg.perception.gap_m == 0.4 and cfg.perception.depth.enabled
    assert cfg.perception.depth.mount_rpy_deg == (0.0, 15.0, 0.0) and cfg.perception.depth.max_pixels == 2000


async def _service_reads(tmp_path: Path) -> dict[str, Any]:
    port = free_tcp_port()
    cfg = load_service_config(None, vehicle="cam", **{
        "log.path": str(tmp_path / "f.jsonl"), "telemetry.enabled": True,
        "telemetry.listen": (f"tcp/127.0.0.1:{port}",), "telemetry.connect": (),
        "perception.depth": replace_depth()})
    link = FakeLink()
    svc = await Service.create(cfg, link)
    driver = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))     # a ROS 2 node's session, as it were
    loop = asyncio.get_running_loop()

    boot_ms = [400]

    async def until(cond: Any, timeout: float = 10.0, tick: bool = False) -> None:
        """Wait for cond; with tick, a state now and then, since the tick is what folds stored frames in."""
        end = loop.time() + timeout
        while not cond():
            assert loop.time() < end
            if tick:
                boot_ms[0] += 20
                link.feed(M.MAVLink_local_position_ned_message(boot_ms[0], 0.0, 0.0, -1.0, 0, 0, 0).pack(enc))
            await asyncio.sleep(0.01)

    try:
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        link.feed(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(enc))
        for ms in range(20, 420, 20):             # hovering 1 m up, facing east (ENU yaw 0: the identity)
            link.feed(M.MAVLink_attitude_quaternion_message(ms, *ros_ned_east(), 0, 0, 0).pack(enc))
            link.feed(M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0, 0, 0).pack(enc))
            await asyncio.sleep(0)
        gid = bytes(16)
        info_key = f"0/camera/camera/depth/camera_info/sensor_msgs::msg::dds_::CameraInfo_/{JAZZY_INFO}"
        image_key = f"0/camera/camera/depth/image_rect_raw/sensor_msgs::msg::dds_::Image_/{JAZZY_IMAGE}"
        depth = np.zeros((60, 106), dtype=np.uint16)
        depth[20:41, 40:67] = 2900                 # a patch 2.9 m ahead of the lens, 0.1 m ahead of the centre
        depth[45, 50] = 11000                      # beyond the 10 m range: no return
        now = time.time_ns()
        driver.put(info_key, _their_info(now, CAM), attachment=_their_attachment(1, now, gid))
        assert svc.view.depth is not None
        await until(lambda: svc.view.depth is not None and svc.view.depth.intr == CAM)
        driver.put(image_key, _their_image(now, depth), attachment=_their_attachment(1, now, gid))
        await until(lambda: svc.view.received["depth_image"] == 1, tick=True)
        stale = now - 2 * 10**9                    # two seconds old: past max_age_s, dropped and counted
        driver.put(image_key, _their_image(stale, depth), attachment=_their_attachment(2, stale, gid))
        await until(lambda: svc.view.dropped["depth_image"] == 1)
        obs = svc.view.tracker.obstacles(svc.now(), 1.0)
        return {"pos": obs.pos_m, "radius": obs.radius_m, "half": obs.half_height_m,
                "points": svc.view.points["depth_image"][0], "range_t": svc.view.range_t}
    finally:
        driver.close()
        svc.close()


def replace_depth() -> Any:
    from companion.perception.depth import DepthInputConfig

    return DepthInputConfig(enabled=True)


def ros_ned_east() -> tuple[float, float, float, float]:
    """ATTITUDE_QUATERNION (NED/FRD) of a level vehicle heading east: yaw 90 degrees clockwise from north."""
    return (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))


def test_service_reads_a_depth_image_an_independent_library_encoded(tmp_path: Path) -> None:
    """The patch lies 3 m east of the vehicle (2.9 m from the lens, which is 0.1 m ahead), 0.65 m either side of
    the camera's axis and from about 0.45 m to 1.5 m up: the tracker's obstacles cover it and nothing else."""
    out = asyncio.run(_service_reads(tmp_path))
    pts = out["points"]
    assert len(pts) == 21 * 27
    assert np.allclose(pts[:, 0], 3.0, atol=1e-6)
    assert pts[:, 1].min() == pytest.approx(-0.65, abs=0.06) and pts[:, 1].max() == pytest.approx(0.65, abs=0.06)
    assert pts[:, 2].min() == pytest.approx(0.46, abs=0.06) and pts[:, 2].max() == pytest.approx(1.54, abs=0.06)
    pos, r = out["pos"], out["radius"]
    assert len(pos) >= 1
    assert np.all(np.abs(pos[:, 0] - 3.0) < 0.45)
    assert np.all(np.abs(pos[:, 1]) - r < 0.7)
    assert np.all((pos[:, 2] > 0.4) & (pos[:, 2] < 1.6))
    assert math.isfinite(out["range_t"])


def test_bridge_frames_are_rmw_zenoh_samples_the_independent_library_reads() -> None:
    """The bridge's camera, 2 m short of a wall in single-static's world: every frame comes on the Image and
    CameraInfo keys with an attachment rmw_zenoh can read (sequence numbers counting up, one GID per topic), and
    the independent library decodes them: 16UC1 in mm at 106 x 60, K as the camera's own."""
    from dataclasses import replace

    from hil_bridge.bridge import Bridge
    from hil_bridge.config import BridgeConfig
    from hil_bridge.depth import DepthConfig
    from hil_bridge.zenoh_pub import ZenohConfig

    port = free_tcp_port()
    cfg = replace(BridgeConfig(), scenario="single-static", spawn="start", ground_truth=None,
                  zenoh=ZenohConfig(enabled=True, vehicle="b1", listen=(f"tcp/127.0.0.1:{port}",)),
                  depth=DepthConfig(enabled=True, rate_hz=30.0, points_topic="/camera/camera/depth/color/points"))
    got: dict[str, list[tuple[bytes, bytes]]] = {"image": [], "info": [], "points": []}
    lock, enough = threading.Lock(), threading.Event()

    def keep(kind: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            att = sample.attachment
            with lock:
                got[kind].append((bytes(sample.payload.to_bytes()), bytes(att.to_bytes()) if att else b""))
                if all(len(v) >= 3 for v in got.values()):
                    enough.set()
        return cb

    bridge = Bridge.create(cfg)
    sub = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        subs = [sub.declare_subscriber(f"0/camera/camera/depth/image_rect_raw/sensor_msgs::msg::dds_::Image_/"
                                       f"{JAZZY_IMAGE}", keep("image")),
                sub.declare_subscriber(f"0/camera/camera/depth/camera_info/sensor_msgs::msg::dds_::CameraInfo_/"
                                       f"{JAZZY_INFO}", keep("info")),
                sub.declare_subscriber("0/camera/camera/depth/color/points/sensor_msgs::msg::dds_::PointCloud2_/*",
                                       keep("points"))]
        assert bridge.camera is not None
        end = time.monotonic() + 20.0
        while not enough.is_set() and time.monotonic() < end:     # steps until three frames of each have come
            bridge.step()
            if bridge.steps % 8 == 0:
                enough.wait(0.01)
        assert enough.is_set()
        del subs
    finally:
        sub.close()
        bridge.close()
    with lock:
        image, info, points = got["image"][0], got["info"][0], got["points"][0]
        seqs = [ros2.read_attachment(a)[0] for _, a in got["image"][:3]]
        gids = {ros2.read_attachment(a)[2] for _, a in got["image"]}
    assert seqs == sorted(seqs) and len(set(seqs)) == 3 and len(gids) == 1
    assert ros2.read_attachment(info[1])[2] not in gids
    img = _dec(IMAGE, IMAGE_DEF)(image[0])
    assert (img.encoding, img.width, img.height, img.step) == ("16UC1", 106, 60, 212)
    mm = np.frombuffer(bytes(img.data), "<u2").reshape(60, 106)
    seen = mm[mm > 0]
    assert len(seen) > 1000 and seen.max() <= 10_000 and seen.min() >= 200
    k = _dec(INFO, INFO_DEF)(info[0]).k
    assert list(k) == list(bridge.camera.intr.k)
    cloud = _dec(CLOUD, CLOUD_DEF)(points[0])
    assert cloud.width == len(bytes(cloud.data)) // 12 > 0


def test_bench_depth_folds_every_frame_into_tracks() -> None:
    """`companion bench depth`'s frames are all placed (none dropped), the wall and the post above the ground
    become tracks, and each frame's time is measured."""
    from companion.bench import bench_depth, format_depth_bench

    data = bench_depth(frames=30)
    assert data["dropped"] == 0 and data["size_px"] == [106, 60]
    assert data["points_per_frame"] > 500 and data["tracks"] >= 2
    assert 0 < data["frame_us"]["p50"] <= data["frame_us"]["p99"]
    assert "106 x 60" in format_depth_bench(data)
