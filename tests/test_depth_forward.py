"""A depth camera's frames to the autopilot: OBSTACLE_DISTANCE's 72 sectors and the nearest obstacles as
OBSTACLE_DISTANCE_3D, sent from the service's own ids for each frame folded in, and never read back by the
service itself."""

from __future__ import annotations

import math
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig, load_service_config
from companion.core import frames
from companion.core.camera import Intrinsics
from companion.core.errors import ConfigError
from companion.core.ros2 import DepthFrame
from companion.mavlink.fake import FakeLink
from companion.mavlink.link import MavlinkLink
from companion.perception.depth import DepthInputConfig, body_points
from companion.perception.sectors import SECTORS, UINT16_MAX, sector_distances_cm, view_edges_deg
from companion.service import Service
from tests.camera_helpers import camera_service

INTR = Intrinsics.from_fov(106, 60, 87.0, 58.0)
LEVEL = DepthInputConfig(enabled=True, mount_m=(0.0, 0.0, 0.0), stamp_clock="arrival")
HALF_FOV_DEG = 43.5


def _sector_centres_deg() -> np.ndarray:
    c = np.arange(SECTORS) * 5.0
    return np.where(c > 180, c - 360, c)               # clockwise from the heading, -180..180


def _wholly_inside() -> np.ndarray:
    c = _sector_centres_deg()
    return np.abs(c) + 2.5 <= HALF_FOV_DEG


def _wall(depth_m: float = 3.0) -> np.ndarray:
    """A flat wall square across the view, depth_m ahead of the lens."""
    return np.full((INTR.height_px, INTR.width_px), depth_m)


def _drum(range_m: float = 3.0) -> np.ndarray:
    """A vertical cylinder of radius range_m about the lens: every column's horizontal range is range_m."""
    a = INTR.rays()[0, :, 0]                            # x / z of each column
    return np.broadcast_to(range_m / np.sqrt(1.0 + a * a), (INTR.height_px, INTR.width_px)).copy()


def _bins(depth: np.ndarray) -> np.ndarray:
    return sector_distances_cm(body_points(LEVEL, depth, INTR), view_edges_deg(INTR, 0.0), 20, 1000)


def test_a_wall_ahead_reads_its_range_in_the_view_and_unknown_outside() -> None:
    bins = _bins(_drum(3.0))
    inside = _wholly_inside()
    assert inside.sum() == 17                              # -40 .. 40 degrees
    assert np.all(bins[inside] == 300)
    c = _sector_centres_deg()
    assert np.all(bins[np.abs(c) > HALF_FOV_DEG + 2.5] == UINT16_MAX)      # not seen at all: unknown


def test_a_flat_wall_reads_its_nearest_point_in_each_sector() -> None:
    bins = _bins(_wall(3.0))
    c = _sector_centres_deg()
    assert bins[0] == 300                                  # straight ahead
    inside = _wholly_inside()
    # each sector's nearest point lies on its edge nearer the axis (the pixels are under a degree apart)
    nearest_edge = np.radians(np.maximum(np.abs(c[inside]) - 2.5, 0.0))
    assert np.allclose(bins[inside], 300.0 / np.cos(nearest_edge), atol=3)
    assert np.all(np.diff(bins[:9].astype(int)) >= 0)      # farther off the axis, farther away


def test_a_sector_seen_with_nothing_in_range_is_no_obstacle_and_a_turned_camera_turns_the_sectors() -> None:
    empty = sector_distances_cm(np.zeros((0, 3)), view_edges_deg(INTR, 0.0), 20, 1000)
    inside = _wholly_inside()
    assert np.all(empty[inside] == 1001) and np.all(empty[~inside] == UINT16_MAX)
    left = sector_distances_cm(np.zeros((0, 3)), view_edges_deg(INTR, 90.0), 20, 1000)
    assert left[54] == 1001 and left[0] == UINT16_MAX           # looking left: 270 degrees clockwise is seen


# ---- the service sends them, and does not hear them ------------------------------------------------------
def _cfg(tmp_path: Path, forward: bool, **more: Any) -> ServiceConfig:
    depth = DepthInputConfig(enabled=True, stamp_clock="arrival", mount_m=(0.0, 0.0, 0.0),
                             forward_to_autopilot=forward)
    return load_service_config(None, vehicle="cam", **{
        "log.path": str(tmp_path / "f.jsonl"), "lockstep": True, "telemetry.enabled": True,
        "perception.depth": depth, **more})  # type: ignore[arg-type]


def _service(cfg: ServiceConfig) -> tuple[Service, FakeLink]:
    svc, link = camera_service(cfg, INTR)
    q = frames.euler_to_quat(0.0, 0.0, frames.yaw_enu_to_ned(math.pi / 2))    # heading north
    link.feed(M.MAVLink_attitude_quaternion_message(2000, *q.tolist(), 0, 0, 0))
    link.feed(M.MAVLink_local_position_ned_message(2000, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0))
    return svc, link


def _frame(svc: Service, depth: Any) -> None:
    """A frame as the camera's subscriber hands it over, then folded in as the next tick does."""
    svc.view.depth_image(DepthFrame(0.0, "cam", depth))
    svc.view.fuse(svc.now())


def test_each_frame_goes_to_the_autopilot_from_the_services_ids_when_enabled(tmp_path: Path) -> None:
    svc, link = _service(_cfg(tmp_path, True))
    _frame(svc, _wall(3.0))
    _frame(svc, _wall(3.0))
    assert svc.view.received["depth_image"] == 2
    od = link.sent_of("OBSTACLE_DISTANCE")
    assert len(od) == 2
    m = od[-1]
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 196)
    assert m.frame == M.MAV_FRAME_BODY_FRD and m.increment_f == 5.0 and m.angle_offset == 0.0
    assert (m.min_distance, m.max_distance) == (20, 1000) and m.time_usec == 2_000_000
    d = np.array(m.distances)
    assert d[0] == 300 and d[36] == UINT16_MAX
    three = link.sent_of("OBSTACLE_DISTANCE_3D")
    per_frame = len(three) // 2
    assert 1 <= per_frame <= 8 and len(three) == 2 * per_frame
    first = three[:per_frame]
    assert [o.obstacle_id for o in first] == list(range(per_frame))
    assert all(o.frame == M.MAV_FRAME_BODY_FRD and o.time_boot_ms == 2000 and o.max_distance == 10.0 for o in first)
    xs = [o.x for o in first]
    assert min(xs) == pytest.approx(3.0, abs=0.05) and all(abs(o.z) <= 1.5 for o in first)   # the wall, ahead


def test_nothing_goes_to_the_autopilot_when_disabled(tmp_path: Path) -> None:
    svc, link = _service(_cfg(tmp_path, False))
    _frame(svc, _wall(3.0))
    assert svc.view.received["depth_image"] == 1
    assert not link.sent_of("OBSTACLE_DISTANCE") and not link.sent_of("OBSTACLE_DISTANCE_3D")


def _echo(svc: Service, link: FakeLink) -> None:
    """What the service sent, heard back as its own component (a router that reflects it)."""
    scan = M.MAVLink_obstacle_distance_message(0, 0, [150] * 72, 5, 20, 1000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)
    link.feed(scan, src_system=1, src_component=196)


def test_the_service_does_not_hear_its_own_forwarded_scan(tmp_path: Path) -> None:
    svc, link = _service(_cfg(tmp_path, True))
    _frame(svc, _wall(3.0))
    link.feed(link.sent_of("OBSTACLE_DISTANCE")[-1], src_system=1, src_component=196)
    _echo(svc, link)
    assert svc.view.received["OBSTACLE_DISTANCE"] == 0 and (1, 196) in svc.view.foreign_sources
    link.feed(M.MAVLink_obstacle_distance_message(0, 0, [150] * 72, 5, 20, 1000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD),
              src_system=1, src_component=158)                      # a driver beside it is still read
    assert svc.view.received["OBSTACLE_DISTANCE"] == 1
    # without forwarding the service's component is a sensor source, as it always was
    svc2, link2 = _service(_cfg(tmp_path, False))
    _echo(svc2, link2)
    assert svc2.view.received["OBSTACLE_DISTANCE"] == 1


def test_the_link_drops_its_own_forwarded_scan_from_any_address(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    cfg = _cfg(tmp_path, True, **{"mavlink.url": f"udpin:127.0.0.1:{port}"})
    assert cfg.range_sources() == {(1, 158)}
    link = MavlinkLink.from_config(cfg.mavlink, 1.5, cfg.range_sources())
    try:
        own = M.MAVLink(None, srcSystem=1, srcComponent=196)
        scan = bytes(M.MAVLink_obstacle_distance_message(0, 0, [150] * 72, 5, 20, 1000, 5.0, 0.0,
                                                         M.MAV_FRAME_BODY_FRD).pack(own))
        assert link.accept_datagram(scan, ("127.0.0.1", 40002), 0.0) == []
        peripheral = M.MAVLink(None, srcSystem=1, srcComponent=158)
        scan2 = bytes(M.MAVLink_obstacle_distance_message(0, 0, [150] * 72, 5, 20, 1000, 5.0, 0.0,
                                                          M.MAV_FRAME_BODY_FRD).pack(peripheral))
        assert len(link.accept_datagram(scan2, ("127.0.0.1", 40003), 0.1)) == 1
    finally:
        link.close()


def test_forwarding_is_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="forward_to_autopilot"):
        DepthInputConfig(forward_to_autopilot=True).validate()
    with pytest.raises(ConfigError, match=r"mavlink\.sensor_sources"):
        _cfg(tmp_path, True, **{"mavlink.sensor_sources": ((1, 158), (1, 196))}).validate()
