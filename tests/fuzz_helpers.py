"""MAVLink fuzzing shared by tests/test_fuzz.py (bounded) and bench/robustness/fuzz.py (100,000+ frames).

`datagrams(seed)` yields hostile UDP payloads of every kind: random bytes, well-formed frames of
the types the target handles (and of any type) with random field values (NaN, inf, extremes),
truncated frames, bit-flipped frames (with the CRC left broken, or fixed so the flipped values get
through), MAVLink 1 frames, several frames to a datagram, and foreign system ids. Two targets take
them: the service (the real link's datagram decoding, then VehicleView.handle and the tick, on a
FakeLink that captures what it sends) and the bridge (datagrams over loopback into its MAVLink
face, the simulation stepping between bursts). Each reports crashes (exceptions that escaped, or
an error the tick loop had to catch), non-finite setpoints (the bridge's: infinite, as NaN there marks
an axis left free), non-finite vehicle state, and the sizes of its state.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import socket
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M
from pymavlink.generator.mavcrc import x25crc

from companion.config import load_service_config
from companion.mavlink.fake import FakeLink
from companion.mavlink.link import MavlinkLink
from companion.service import Service
from hil_bridge.bridge import Bridge
from hil_bridge.config import BridgeConfig
from hil_bridge.mavlink_link import LinkConfig
from tests.bridge_helpers import free_port

SERVICE_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "EXTENDED_SYS_STATE",
                 "OBSTACLE_DISTANCE", "DISTANCE_SENSOR", "OBSTACLE_DISTANCE_3D", "STATUSTEXT", "COMMAND_ACK")
BRIDGE_TYPES = ("COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET",
                "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "PING", "TIMESYNC", "SET_MODE",
                "MISSION_REQUEST_LIST", "HEARTBEAT")
_BY_NAME = {cls.msgname: cls for cls in M.mavlink_map.values()}
_INT_RANGE = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-2 ** 63, 2 ** 63 - 1),
              "uint64_t": (0, 2 ** 64 - 1)}
_F32_MAX = 3.4e38


def _number(rng: random.Random, ftype: str) -> Any:
    if ftype in ("float", "double"):
        r = rng.random()
        if r < 0.15:
            return rng.choice([math.nan, math.inf, -math.inf])
        if r < 0.25:
            return rng.choice([_F32_MAX, -_F32_MAX, 1e-45, -0.0, 0.0])
        return rng.gauss(0.0, 1.0) * 10 ** rng.randint(-3, 6)
    lo, hi = _INT_RANGE[ftype]
    r = rng.random()
    if r < 0.3:
        return rng.choice([lo, hi, 0, 1])
    if r < 0.6:
        return rng.randint(max(lo, -1000), min(hi, 1000))
    return rng.randint(lo, hi)


def random_message(rng: random.Random, name: str) -> Any:
    """A message of type `name` with every field random within its wire type (so it packs)."""
    cls = _BY_NAME[name]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[Any] = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[fname]
        if ftype == "char":
            args.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, max(n, 1)))))
        elif n:
            args.append([_number(rng, ftype) for _ in range(n)])
        else:
            args.append(_number(rng, ftype))
    return cls(*args)


def recrc(frame: bytearray) -> bytearray:
    """Fix a MAVLink 2 frame's CRC after its bytes were changed (so the changed values are decoded)."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return frame
    n = frame[1]
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    cls = M.mavlink_map.get(msg_id)
    if cls is None or len(frame) < 12 + n:
        return frame
    crc = x25crc(bytes(frame[1:10 + n]))
    crc.accumulate(struct.pack("B", cls.crc_extra))
    frame[10 + n:12 + n] = struct.pack("<H", crc.crc)
    return frame


def datagrams(seed: int, types: tuple[str, ...], src: tuple[int, int] = (1, 1)) -> Iterator[bytes]:
    """An endless, seeded stream of hostile datagrams aimed at a target that handles `types`."""
    rng = random.Random(seed)
    mine = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    foreign = M.MAVLink(None, srcSystem=77, srcComponent=1)
    names = sorted(_BY_NAME)

    def frame() -> bytearray:
        name = rng.choice(types) if rng.random() < 0.8 else rng.choice(names)
        enc = mine if rng.random() < 0.9 else foreign
        enc.seq = rng.randrange(256)
        msg = random_message(rng, name)
        return bytearray(msg.pack(enc, force_mavlink1=msg.get_msgId() < 256 and rng.random() < 0.05))

    while True:
        kind = rng.random()
        if kind < 0.12:                                             # random bytes, sometimes with a start byte
            data = bytearray(rng.randrange(256) for _ in range(rng.randint(1, 300)))
            if rng.random() < 0.5:
                data[0] = 0xFD
            yield bytes(data)
        elif kind < 0.55:
            yield bytes(frame())
        elif kind < 0.65:                                           # truncated
            f = frame()
            yield bytes(f[:rng.randrange(1, len(f))])
        elif kind < 0.9:                                            # bit flips, the CRC broken or fixed
            f = frame()
            for _ in range(rng.randint(1, 4)):
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            yield bytes(recrc(f) if rng.random() < 0.7 else f)
        else:                                                       # several frames, maybe garbage between
            parts = [frame() for _ in range(rng.randint(2, 6))]
            if rng.random() < 0.5:
                parts.insert(rng.randrange(len(parts)), bytearray(rng.randrange(256) for _ in range(9)))
            yield bytes(b"".join(parts))


@dataclass
class FuzzResult:
    frames: int = 0
    crashes: int = 0
    nonfinite_setpoints: int = 0
    setpoints: int = 0
    first_crash: str = ""
    sizes: dict[str, int] = field(default_factory=dict)


class _Errors(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record.getMessage())


def _finite_setpoint(m: Any) -> bool:
    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
        vals = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw]
    else:
        vals = [*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust]
    return all(math.isfinite(v) for v in vals)


def fuzz_service(n: int, seed: int, tmp: Path) -> FuzzResult:
    """n hostile datagrams at the service, a valid state message between bursts so it keeps ticking."""
    cfg = load_service_config(None, lockstep=True, goal_m=(0.0, 5.0, 1.0), **{"log.path": str(tmp / "fuzz.jsonl")})
    fake = FakeLink()
    svc = asyncio.run(Service.create(cfg, fake))
    decoder = MavlinkLink(f"udpin:127.0.0.1:{free_port()}", 1, 196)    # the real link's datagram decoding
    peer = ("127.0.0.1", 40000)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    errors = _Errors()
    log = logging.getLogger("companion")
    log.addHandler(errors)
    out = FuzzResult()
    gen = datagrams(seed, SERVICE_TYPES)
    ms = 0
    try:
        decoder.accept_datagram(M.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(enc), peer, 0.0)
        for i in range(n):
            if i % 20 == 0:                      # valid traffic: heartbeat (PX4 offboard, armed) and state
                ms += 20
                for msg in (M.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
                            M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)):
                    for m in decoder.accept_datagram(msg.pack(enc), peer, ms / 1000):
                        svc.receive(m)
            data = next(gen)
            out.frames += 1
            try:
                for m in decoder.accept_datagram(data, peer, ms / 1000):
                    svc.receive(m)
            except Exception as e:  # what the fuzz looks for
                out.crashes += 1
                out.first_crash = out.first_crash or f"{type(e).__name__}: {e}"
            for m in fake.sent:
                if m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
                    out.setpoints += 1
                    out.nonfinite_setpoints += not _finite_setpoint(m)
            fake.sent.clear()
        out.crashes += len(errors.records)
        out.first_crash = out.first_crash or (errors.records[0] if errors.records else "")
        v = svc.view
        out.sizes = {"texts": len(v.texts), "acks": len(v.acks), "received_types": len(v.received),
                     "dropped_types": len(v.dropped), "tracks": len(v.tracker.obstacles(svc.now(), 1.0)),
                     "points_sources": len(v.points), "compute_samples": len(svc.stats.compute_us),
                     "parser_buffer": len(decoder._rx.buf)}
        out.sizes["nonfinite_state"] = int(not (np.all(np.isfinite(v.pos_m)) and np.all(np.isfinite(v.vel_mps))))
    finally:
        log.removeHandler(errors)
        decoder.close()
        svc.close()
    return out


def fuzz_bridge(n: int, seed: int, burst: int = 50, profile: str = "onboard") -> FuzzResult:
    """n hostile datagrams over loopback at the bridge's MAVLink face (an offboard-API link, or a ground
    station's with profile="gcs"), the simulation stepping between bursts."""
    client_port = free_port()
    links = (LinkConfig("offboard" if profile == "onboard" else "gcs", free_port(), client_port, profile=profile),)
    bridge = Bridge.create(replace(BridgeConfig(ground_truth=None), links=links).validate())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", client_port))
    sock.setblocking(False)
    dest = ("127.0.0.1", links[0].local_port)
    out = FuzzResult()
    gen = datagrams(seed, BRIDGE_TYPES, src=(255, 190))
    n_params = len(bridge.face.params.names)
    try:
        while out.frames < n:
            k = min(burst, n - out.frames)
            for _ in range(k):
                sock.sendto(next(gen), dest)
            out.frames += k
            try:
                while bridge.face.poll():        # everything sent so far (loopback delivers before sendto returns)
                    pass
                for _ in range(2):
                    bridge.step()
            except Exception as e:  # what the fuzz looks for
                out.crashes += 1
                out.first_crash = out.first_crash or f"{type(e).__name__}: {e}"
            sp = bridge.autopilot.setpoint
            if sp is not None:
                out.setpoints += 1
                vals = [x for a in (sp.pos_m, sp.vel_mps, sp.rates_rad_s) if a is not None for x in np.ravel(a)]
                vals += [x for x in (sp.yaw_rad, sp.yaw_rate_rad_s) if x is not None]
                # NaN marks an axis the setpoint leaves free (PX4's type_mask semantics); inf is never valid
                out.nonfinite_setpoints += any(math.isinf(float(x)) for x in vals)
            st = bridge.physics.state()
            out.sizes["nonfinite_state"] = out.sizes.get("nonfinite_state", 0) + int(
                not (np.all(np.isfinite(st.pos_m)) and np.all(np.isfinite(st.vel_mps))))
            while True:
                try:
                    sock.recv(65535)
                except BlockingIOError:
                    break
        link = bridge.face.links[0]
        out.sizes.update({"scheduled": len(bridge.face.scheduled), "intervals": len(link.intervals_s),
                          "pending": len(link.pending), "bad_frames": link.bad,
                          "params_added": len(bridge.face.params.names) - n_params,
                          "handler_errors": bridge.face.stats.handler_errors})
    finally:
        sock.close()
        bridge.close()
    return out


def loopback_udp() -> socket.socket:
    """A non-blocking UDP socket on a free loopback port (a stranger, or a counting client)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def drain(s: socket.socket) -> int:
    """Datagrams waiting on s, read and counted."""
    n = 0
    while True:
        try:
            s.recv(65535)
        except BlockingIOError:
            return n
        n += 1
