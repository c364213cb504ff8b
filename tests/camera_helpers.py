"""A service with a depth camera on a fake link, armed in OFFBOARD on PX4: the depth tests' common start."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ServiceConfig
from companion.core.camera import Intrinsics
from companion.mavlink.fake import FakeLink
from companion.service import Service


def camera_service(cfg: ServiceConfig, intr: Intrinsics) -> tuple[Service, FakeLink]:
    """The service (no Zenoh: frames are handed to the view as its subscriber would), its camera's intrinsics
    already heard, after one heartbeat of an armed PX4 in OFFBOARD."""
    link = FakeLink()
    svc = Service(cfg, link)
    link.start(svc.receive)
    assert svc.view.depth is not None
    svc.view.depth.intr = intr
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
    link.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, 6 << 16, 4, 3))
    return svc, link
