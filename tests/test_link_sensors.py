"""A companion-side sensor (a depth camera or lidar driver beside the service) sends range messages to the
service's UDP port from its own socket: they are read when their system/component is a configured sensor
source; nothing else from that address is, and nothing is ever sent to it."""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.mavlink.link import MavlinkLink
from tests.bridge_helpers import free_port

AP = M.MAVLink(None, srcSystem=1, srcComponent=1)
CAMERA = M.MAVLink(None, srcSystem=1, srcComponent=158)
OTHER = M.MAVLink(None, srcSystem=1, srcComponent=42)


def _scan(mav: M.MAVLink) -> bytes:
    return bytes(M.MAVLink_obstacle_distance_message(0, 0, [500] * 72, 5, 10, 2000, 5.0, 0.0,
                                                     M.MAV_FRAME_BODY_FRD).pack(mav))


def test_sensor_sources_are_read_from_their_own_address_and_never_answered() -> None:
    port = free_port()
    cfg = load_service_config(None, **{"mavlink.url": f"udpin:127.0.0.1:{port}"})
    link = MavlinkLink.from_config(cfg.mavlink)
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    sensor.setblocking(False)
    try:
        autopilot = ("127.0.0.1", 40001)
        hb = bytes(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(AP))
        assert [m.get_type() for m in link.accept_datagram(hb, autopilot, 0.0)] == ["HEARTBEAT"]
        addr = sensor.getsockname()
        got = link.accept_datagram(_scan(CAMERA), addr, 0.1)
        assert [m.get_type() for m in got] == ["OBSTACLE_DISTANCE"] and link.sensor_frames == 1
        # the same address posing as the autopilot, or a component that is no configured source: dropped
        fake_hb = bytes(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(CAMERA))
        assert link.accept_datagram(fake_hb, addr, 0.2) == []
        assert link.accept_datagram(_scan(OTHER), addr, 0.3) == []
        assert link.counters().strangers == 2
        link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))            # our traffic goes to the autopilot only
        try:
            leaked = sensor.recv(65535)
        except BlockingIOError:
            leaked = b""
        assert leaked == b"" and link.counters().peer == autopilot
    finally:
        sensor.close()
        link.close()
