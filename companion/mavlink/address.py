"""Where the service's MAVLink link connects: its URL, a HOST:PORT address, and an exclusive UDP bind.

Checked when the config loads (companion.config names the field of a bad value) and used again when the
link opens (companion.mavlink.link).
"""

from __future__ import annotations

import errno
import socket

Address = tuple[str, int]


class PortInUseError(OSError):
    """A UDP port another process (or another instance) holds; the message names the port."""


def bind_udp(host: str, port: int, what: str) -> socket.socket:
    """A UDP socket bound to host:port, exclusively (no SO_REUSEADDR): a held port raises PortInUseError.

    `what` names the setting the port came from (it becomes the error's filename, e.g. mavlink.url=...).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        if e.errno == errno.EADDRINUSE:
            raise PortInUseError(errno.EADDRINUSE, f"UDP port {port} on {host} is already in use "
                                 "(is another instance running?)", what) from None
        raise OSError(e.errno, f"cannot bind UDP {host}:{port}: {e.strerror or e}", what) from None
    return sock


def parse_url(url: str) -> tuple[str, int | None]:
    """pymavlink device string and baud for a URL: udpin:HOST:PORT, udpout:, tcp:, /dev/ttyX:BAUD."""
    if url.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")):
        host_port = url.split(":", 1)[1]
        if ":" not in host_port or not host_port.rsplit(":", 1)[1].isdigit():
            raise ValueError(f"mavlink.url={url!r}: expected {url.split(':')[0]}:HOST:PORT")
        if not 1 <= int(host_port.rsplit(":", 1)[1]) <= 65535:
            raise ValueError(f"mavlink.url={url!r}: the port must be 1-65535")
        return url, None
    if url.startswith("/dev/") or url.startswith("COM"):
        dev, _, baud = url.partition(":")
        if not baud.isdigit():
            raise ValueError(f"mavlink.url={url!r}: a serial device needs a baud rate, e.g. /dev/ttyAMA0:921600")
        return dev, int(baud)
    raise ValueError(f"mavlink.url={url!r}: use udpin:, udpout:, tcp: or a serial device with :BAUD")


def parse_address(text: str, field_name: str) -> Address:
    """HOST:PORT as an IPv4 (address, port); raises ValueError naming the field."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{field_name}={text!r}: expected HOST:PORT with a port 1-65535")
    try:
        return socket.gethostbyname(host), int(port)
    except OSError:
        raise ValueError(f"{field_name}={text!r}: {host!r} is not an IPv4 address or a known host name") from None
