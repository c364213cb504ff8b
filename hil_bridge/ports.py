"""Ports of the bridge's MAVLink links as PX4 SITL numbers them (ROMFS px4-rc.mavlink), and a port check.

Instance N of PX4 SITL binds its offboard link on 14580 + N and sends to the offboard client on
14540 + N (14549 from N = 10 on, so as not to reach the ground station's 14550); its ground-station
link binds 18570 + N and sends to 14550 whatever N is. Here every link's local port moves by N and
every onboard-profile link's client port by min(N, 9); a ground-station profile link keeps its
client port. The client ports can also be set one by one (--offboard-port, --gcs-port).
"""

from __future__ import annotations

import argparse
import socket
from dataclasses import replace

from hil_bridge.mavlink_link import LinkConfig

MAX_REMOTE_SHIFT = 9      # PX4: instances past 9 share the offboard client port 14549


class PortError(ValueError):
    """A port option or a port already taken; the message names the option or the port."""


def with_ports(links: tuple[LinkConfig, ...], instance: int | None = None, offboard_port: int | None = None,
               gcs_port: int | None = None) -> tuple[LinkConfig, ...]:
    """The links shifted to a PX4 SITL instance, then the named links' client ports replaced."""
    if instance is not None:
        if instance < 0:
            raise PortError(f"--instance {instance}: must be 0 or more")
        links = tuple(replace(lk, local_port=lk.local_port + instance,
                              remote_port=lk.remote_port + (min(instance, MAX_REMOTE_SHIFT)
                                                            if lk.profile == "onboard" else 0))
                      for lk in links)
    for option, name, port in (("--offboard-port", "offboard", offboard_port), ("--gcs-port", "gcs", gcs_port)):
        if port is None:
            continue
        if not any(lk.name == name for lk in links):
            raise PortError(f"{option} {port}: there is no link named {name!r} (links: "
                            f"{', '.join(lk.name for lk in links)})")
        links = tuple(replace(lk, remote_port=port) if lk.name == name else lk for lk in links)
    for lk in links:
        try:
            lk.validate()
        except ValueError as e:
            raise PortError(str(e)) from None
    return links


def check_free(links: tuple[LinkConfig, ...]) -> None:
    """Bind and release each link's local port, so a port in use is reported (by number) before the
    simulation loads; Bridge.create reports one taken in between the same way."""
    for lk in links:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((lk.host, lk.local_port))
            except OSError as e:
                raise PortError(bind_error(lk, e)) from None


def bind_error(lk: LinkConfig, e: OSError) -> str:
    return (f"cannot bind the {lk.name} link to UDP {lk.host}:{lk.local_port}: {e.strerror or e} "
            "(another hil-bridge or PX4 SITL? pick another with --instance N)")


def add_port_options(ap: argparse.ArgumentParser) -> None:
    """The port options of `hil-bridge` (applied to the config's links by with_ports)."""
    g = ap.add_argument_group(
        "ports (PX4 SITL's convention)",
        "By default the offboard link binds 127.0.0.1:14580 and sends to the offboard client on 14540; the "
        "ground-station link binds 18570 and sends to 14550. --instance N shifts them as PX4 SITL instance N: "
        "local ports 14580+N and 18570+N, offboard client 14540+N (14549 for N > 9), ground station still 14550.")
    g.add_argument("--instance", type=int, metavar="N", help="PX4 SITL instance number (default 0)")
    g.add_argument("--offboard-port", type=int, metavar="PORT",
                   help="UDP port the offboard client (MAVSDK, the companion) listens on")
    g.add_argument("--gcs-port", type=int, metavar="PORT",
                   help="UDP port the ground station (QGroundControl, MAVProxy) listens on")


PORT_OPTIONS = ("instance", "offboard_port", "gcs_port")
