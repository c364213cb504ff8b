"""The direct MAVLink path (companion/core/mavfast.py): frames byte for byte pymavlink's, messages equal to
pymavlink's decoding, and anything it does not take (signed, text fields, damage) handled by pymavlink."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core import mavfast, signing

_INT = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
        "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
        "int64_t": (-2**63, 2**63 - 1), "uint8_t_mavlink_version": (0, 255)}
NUMERIC = sorted((s.cls for s in mavfast._SPECS.values()), key=lambda c: c.id)


class _Capture:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def _value(ftype: str, rng: random.Random) -> object:
    if ftype in _INT:
        lo, hi = _INT[ftype]
        return rng.choice([0, lo, hi, rng.randint(lo, hi)])
    if ftype == "float":
        return struct.unpack("<f", struct.pack("<f", rng.choice([0.0, rng.uniform(-1e4, 1e4)])))[0]
    assert ftype == "double", ftype
    return rng.choice([0.0, rng.uniform(-1e9, 1e9)])


def _random_message(cls: type, rng: random.Random) -> object:
    args = []
    for name, ftype, n in zip(cls.fieldnames, cls.fieldtypes, [cls.array_lengths[o] for o in cls.orders],
                              strict=True):
        args.append([_value(ftype, rng) for _ in range(n)] if n else _value(ftype, rng))
        assert name
    return cls(*args)


def _pair(system: int = 7, component: int = 191) -> tuple[M.MAVLink, mavfast.FastMAVLink, _Capture, _Capture]:
    slow_out, fast_out = _Capture(), _Capture()
    return (M.MAVLink(slow_out, srcSystem=system, srcComponent=component),
            mavfast.FastMAVLink(fast_out, srcSystem=system, srcComponent=component), slow_out, fast_out)


def test_every_numeric_message_class_is_covered_and_the_hot_ones_are_among_them() -> None:
    hot = {M.MAVLink_local_position_ned_message, M.MAVLink_attitude_quaternion_message,
           M.MAVLink_obstacle_distance_message, M.MAVLink_distance_sensor_message,
           M.MAVLink_set_position_target_local_ned_message, M.MAVLink_heartbeat_message}
    assert hot <= set(NUMERIC)
    assert M.MAVLink_statustext_message not in NUMERIC          # a text field: pymavlink's path


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(0, len(NUMERIC) - 1), seq=st.integers(0, 255))
def test_frames_are_byte_for_byte_pymavlinks(seed: int, k: int, seq: int) -> None:
    rng = random.Random(seed)
    cls = NUMERIC[k]
    slow, fast, slow_out, fast_out = _pair()
    slow.seq = fast.seq = seq
    for _ in range(3):
        msg = _random_message(cls, rng)
        slow.send(msg)
        fast.send(msg)
    assert fast_out.frames == slow_out.frames
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == \
        (slow.seq, slow.total_packets_sent, slow.total_bytes_sent)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), ks=st.lists(st.integers(0, len(NUMERIC) - 1), min_size=1, max_size=5))
def test_a_datagram_decodes_to_pymavlinks_messages(seed: int, ks: list[int]) -> None:
    rng = random.Random(seed)
    sender, _, out, _ = _pair(system=rng.randint(1, 255), component=rng.randint(0, 255))
    for k in ks:
        sender.send(_random_message(NUMERIC[k], rng))
    datagram = b"".join(out.frames)
    slow = M.MAVLink(None)
    fast = mavfast.FastMAVLink(None)
    want, got = slow.parse_buffer(datagram), fast.parse_buffer(datagram)
    assert [m.to_dict() for m in got] == [m.to_dict() for m in want]
    for g, w in zip(got, want, strict=True):
        assert (g.get_srcSystem(), g.get_srcComponent(), g.get_seq(), g.get_msgId(), g._crc, g._signed) == \
            (w.get_srcSystem(), w.get_srcComponent(), w.get_seq(), w.get_msgId(), w._crc, w._signed)
        assert (g.get_msgbuf(), g.get_payload(), g.get_header().mlen) == \
            (w.get_msgbuf(), w.get_payload(), w.get_header().mlen)
    assert (fast.total_packets_received, fast.total_bytes_received) == \
        (slow.total_packets_received, slow.total_bytes_received)


def test_damage_text_and_signing_go_through_pymavlink() -> None:
    sender, _, out, _ = _pair()
    sender.local_position_ned_send(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    sender.statustext_send(M.MAV_SEVERITY_INFO, b"hello")
    good, text = out.frames
    for datagram in (good[:-1] + bytes([good[-1] ^ 0xFF]), text, good + text, b"\x00" + good, good[:5]):
        slow, fast = M.MAVLink(None, ), mavfast.FastMAVLink(None)
        slow.robust_parsing = fast.robust_parsing = True
        want, got = slow.parse_buffer(datagram), fast.parse_buffer(datagram)
        assert [m.to_dict() for m in got or []] == [m.to_dict() for m in want or []]
    key = bytes(range(1, 33))
    signed_out = _Capture()
    signed = signing.new_mav(signed_out, 1, 1, key, 0)
    signed.local_position_ned_send(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    assert signed_out.frames[0][2] & M.MAVLINK_IFLAG_SIGNED      # signed frames are pymavlink's
    rx = signing.new_mav(None, 2, 1, key, 0)
    assert [m.get_type() for m in rx.parse_buffer(signed_out.frames[0])] == ["LOCAL_POSITION_NED"]
    assert rx.parse_buffer(good)[0].get_type() == "BAD_DATA"     # unsigned on a signed link: refused


@pytest.mark.parametrize("cls", [M.MAVLink_obstacle_distance_message, M.MAVLink_set_position_target_local_ned_message])
def test_trailing_zeros_are_dropped_as_mavlink_2_says(cls: type) -> None:
    rng = random.Random(1)
    msg = _random_message(cls, rng)
    for name in cls.fieldnames:
        v = getattr(msg, name)
        setattr(msg, name, [0] * len(v) if isinstance(v, list) else 0)
    slow, fast, slow_out, fast_out = _pair()
    slow.send(msg)
    fast.send(msg)
    assert fast_out.frames == slow_out.frames and fast_out.frames[0][1] == 1     # one payload byte kept


def _ctor_args(cls: type, rng: random.Random) -> list[object]:
    return [[_value(ftype, rng) for _ in range(n)] if n else _value(ftype, rng)
            for ftype, n in zip(cls.fieldtypes, [cls.array_lengths[o] for o in cls.orders], strict=True)]


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(0, len(NUMERIC) - 1), seq=st.integers(0, 255),
       drop=st.integers(0, 4))
def test_fields_sent_without_a_message_frame_as_the_message_would(seed: int, k: int, seq: int, drop: int) -> None:
    """send_fields(cls, *args) puts out pymavlink's frame of cls(*args), extension fields left out included."""
    rng = random.Random(seed)
    cls = NUMERIC[k]
    slow, fast, slow_out, fast_out = _pair()
    slow.seq = fast.seq = seq
    args = _ctor_args(cls, rng)
    n_ext = len(cls.__init__.__defaults__ or ())
    args = args[:len(args) - min(drop, n_ext)]               # trailing extension fields at their defaults
    slow.send(cls(*args))
    fast.send_fields(cls, *args)
    assert fast_out.frames == slow_out.frames
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == \
        (slow.seq, slow.total_packets_sent, slow.total_bytes_sent)


def test_fields_of_a_signed_link_or_a_text_message_go_through_pymavlink() -> None:
    key = bytes(range(32))
    a, b = signing.new_mav(_Capture(), 1, 1, key), signing.new_mav(_Capture(), 1, 1, key)
    a.signing.timestamp = b.signing.timestamp = 1000
    a.send_fields(M.MAVLink_local_position_ned_message, 10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    frame = a.file.frames[0]
    assert frame[2] & 0x01                                  # signed (incompatibility flag)
    assert b.parse_buffer(frame)[0].x == 1.0               # and verified by the peer
    slow, fast, slow_out, fast_out = _pair()
    slow.send(M.MAVLink_statustext_message(6, b"hello"))
    fast.send_fields(M.MAVLink_statustext_message, 6, b"hello")
    assert fast_out.frames == slow_out.frames
    with pytest.raises(TypeError, match="fields"):
        fast.send_fields(M.MAVLink_local_position_ned_message, 10, 1.0)
