"""The real MAVLink link: MAVLink 2 on the wire, URLs checked before anything opens."""

from __future__ import annotations

import socket

import pytest

from companion.mavlink.link import MavlinkLink, parse_url


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_link_speaks_mavlink_2() -> None:
    link = MavlinkLink(f"udpin:127.0.0.1:{_free_udp_port()}", 1, 196)
    try:
        frame = link.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(link.mav)
        assert frame[0] == 0xFD                       # MAVLink 2 start byte (MAVLink 1 is 0xFE)
        assert link.mav.srcComponent == 196
    finally:
        link.close()


@pytest.mark.parametrize("url,why", [("udpin:127.0.0.1:99999", "1-65535"), ("udpin:127.0.0.1", "HOST:PORT"),
                                     ("/dev/ttyAMA0", "baud"), ("http://x", "use udpin")])
def test_bad_urls_are_refused_by_name(url: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_url(url)
