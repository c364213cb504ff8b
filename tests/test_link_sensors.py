"""A companion-side sensor (a depth camera or lidar driver beside the service) sends range messages to the
service's UDP port from its own socket: they are read when their system/component is a configured sensor
source; nothing else from that address is, and nothing is ever sent to it. Frames of message ids the dialect
does not know are placed by their own header: the autopilot's are the autopilot heard."""

from __future__ import annotations

import hashlib
import socket

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.core import signing
from companion.mavlink.fake import FakeLink
from companion.mavlink.frames import known_source, unknown_header
from companion.mavlink.link import MavlinkLink
from companion.perception.tracker import Tracker, TrackerConfig
from companion.service.fusion import VehicleView

AP = M.MAVLink(None, srcSystem=1, srcComponent=1)
CAMERA = M.MAVLink(None, srcSystem=1, srcComponent=158)
OTHER = M.MAVLink(None, srcSystem=1, srcComponent=42)


def free_port() -> int:
    """A free loopback UDP port (this file needs no bridge, so not tests.bridge_helpers')."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


PX4_OWN = (410, 411, 436, 380, 8)     # ids PX4 streams that the ardupilotmega dialect does not know


def _unknown_id(frame: bytes, msg_id: int, key: bytes | None = None) -> bytes:
    """A MAVLink 2 frame turned into one of message id msg_id (its CRC left as it was: it cannot be checked
    without the id's CRC extra), re-signed with key where the frame is signed."""
    f = bytearray(frame)
    f[7], f[8], f[9] = msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16
    if key is not None:
        f[-6:] = hashlib.sha256(key + bytes(f[:-6])).digest()[:6]
    return bytes(f)


def _heartbeat(mav: M.MAVLink) -> bytes:
    return bytes(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(mav))


def _view() -> VehicleView:
    return VehicleView(1, 1, Tracker(TrackerConfig()), lambda: 5.0)


def test_the_autopilots_frames_of_unknown_ids_are_the_autopilot_heard_not_foreign_sources() -> None:
    """PX4's own messages that the dialect does not know came with a blank header: counted as frames from
    'other sources (0, 0)' and never refreshing the autopilot's freshness. Read off the frame's header, they
    are the autopilot's (heard, counted by id); a stranger's stay a stranger's, under its own address."""
    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 196, 1, 1)
    autopilot = ("127.0.0.1", 40002)
    view = _view()
    try:
        assert [m.get_type() for m in link.accept_datagram(_heartbeat(AP), autopilot, 0.0)] == ["HEARTBEAT"]
        frames = b"".join(_unknown_id(_heartbeat(AP), i) for i in PX4_OWN) + _unknown_id(_heartbeat(OTHER), 410)
        got = link.accept_datagram(frames, autopilot, 0.1)
        assert [(m.get_srcSystem(), m.get_srcComponent()) for m in got] == [(1, 1)] * 5 + [(1, 42)]
        assert link.bad_frames == 0
        for m in got:
            view.handle(m)
        assert view.autopilot_t == 5.0 and view.unknown_frames == 5
        assert view.unknown_ids == {i: 1 for i in PX4_OWN}
        assert view.ignored_source == 1 and view.foreign_sources == {(1, 42)}
        assert not view.received and not view.dropped
    finally:
        link.close()
    fake, plain = FakeLink(), _view()                     # a parser that leaves the header blank: read off the bytes
    fake.start(plain.handle)
    fake.feed(_unknown_id(_heartbeat(AP), 436))
    assert plain.autopilot_t == 5.0 and plain.unknown_ids == {436: 1} and plain.ignored_source == 0


def test_with_signing_an_unknown_id_counts_only_with_a_verified_signature() -> None:
    """pymavlink checks no signature on a frame whose id it does not know: the link does, so an unsigned or
    forged frame cannot pose as the autopilot to keep its freshness up."""
    key = bytes(range(1, 33))
    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 196, 1, 1, signing_key=key)
    signer = signing.new_mav(None, 1, 1, key)
    autopilot = ("127.0.0.1", 40003)
    try:
        assert [m.get_type() for m in link.accept_datagram(_heartbeat(signer), autopilot, 0.0)] == ["HEARTBEAT"]
        good = link.accept_datagram(_unknown_id(_heartbeat(signer), 410, key), autopilot, 0.1)
        assert [(m.get_type(), m.get_srcSystem()) for m in good] == [("UNKNOWN_410", 1)]
        unsigned = _unknown_id(_heartbeat(AP), 410)
        forged = _unknown_id(_heartbeat(signer), 411, bytes(32 * [7]))
        replayed = _unknown_id(_heartbeat(signer), 436, key)
        assert link.accept_datagram(replayed, autopilot, 0.2) != []
        for bad in (unsigned, forged, replayed):
            assert link.accept_datagram(bad, autopilot, 0.3) == []
        assert link.bad_frames == 3
    finally:
        link.close()


def test_an_older_pymavlinks_bad_data_for_an_unknown_id_is_read_the_same() -> None:
    """pymavlink versions that refuse an unknown id give BAD_DATA ('unknown MAVLink message ID'): the header
    is read the same, and the link hands it on as the unknown message it is."""
    frame = _unknown_id(_heartbeat(AP), 410)
    bad = M.MAVLink_bad_data(bytearray(frame), "unknown MAVLink message ID 410")
    assert unknown_header(bad) == (1, 1, 410)
    assert unknown_header(M.MAVLink_bad_data(bytearray(frame), "invalid MAVLink CRC")) is None
    assert unknown_header(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)) is None
    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 196, 1, 1)
    try:
        m = known_source(link._rx, bad)
        assert m is not None and m.get_type() == "UNKNOWN_410" and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
        assert known_source(link._rx, M.MAVLink_bad_data(bytearray(b"\x01\x02"), "Bad prefix")) is None
    finally:
        link.close()


def test_a_sensor_sources_address_is_learned_and_kept() -> None:
    link = MavlinkLink(f"udpin:127.0.0.1:{free_port()}", 1, 196, 1, 1,
                       sensor_sources=frozenset({(1, 158), (1, 196)}))
    lidar_mav = M.MAVLink(None, srcSystem=1, srcComponent=196)
    camera, lidar, stranger = ("127.0.0.1", 40010), ("127.0.0.1", 40011), ("127.0.0.1", 40012)
    try:
        hb = bytes(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(AP))
        assert len(link.accept_datagram(hb, ("127.0.0.1", 40001), 0.0)) == 1
        assert len(link.accept_datagram(_scan(CAMERA), camera, 0.1)) == 1
        assert link.accept_datagram(_scan(CAMERA), stranger, 0.2) == []        # 1/158 from another port
        assert len(link.accept_datagram(_scan(lidar_mav), lidar, 0.3)) == 1
        assert link.sensor_at == {(1, 158): camera, (1, 196): lidar}
        bad = link.bad_frames
        for mav in (CAMERA, lidar_mav):                                          # both known: not even parsed
            assert link.accept_datagram(_scan(mav), stranger, 0.4) == []
        assert link.accept_datagram(b"\xfd\x09garbage", stranger, 0.5) == [] and link.bad_frames == bad
        assert len(link.accept_datagram(_scan(CAMERA), camera, 0.6)) == 1
    finally:
        link.close()
