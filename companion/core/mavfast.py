"""pymavlink's MAVLink with the per-frame Python of its common case trimmed: byte-identical frames, equal messages.

Encoding and decoding a frame in pymavlink builds a header object, a CRC object, several bytearrays and,
on receipt, walks the frame byte by byte through its stream parser: about 4 us to send and 8 us to
receive a frame, which lockstep SITL pays some 600 times a simulated second on each side. `FastMAVLink`
does the common case directly: an unsigned MAVLink 2 frame of a message whose fields are all numbers
(the state, setpoint and range messages). The message class's own
`struct` packs or unpacks the payload, and pymavlink's own CRC function checks the frame. Everything
else (signed links, MAVLink 1, text fields, a datagram with anything unusual in it) goes to pymavlink
unchanged. Tests hold the frames and the decoded messages equal to pymavlink's for every numeric class.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_V2 = 0xFD
_CRC_FN: Any = getattr(M, "mcrf4xx", None)   # the C CRC pymavlink uses when fastcrc is installed
_AVAILABLE = _CRC_FN is not None and float(M.WIRE_PROTOCOL_VERSION) == 2.0


def _mcrf4xx(data: bytes, crc: int) -> int:
    return int(_CRC_FN(data, crc))


class _Spec:
    """What framing a message class needs: its payload struct, CRC extra and field layout."""

    __slots__ = (
        "arrays",
        "cls",
        "crc_extra",
        "ctor",
        "defaults",
        "fields",
        "lengths",
        "msgid",
        "size",
        "unpacker",
        "wire",
        "wire_args",
    )

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = bytes((cls.crc_extra,))
        self.msgid = cls.id
        self.fields = operator.attrgetter(*cls.ordered_fieldnames)     # the wire order
        self.arrays = any(n > 0 for n in cls.array_lengths)
        self.lengths = tuple(cls.array_lengths)                       # per wire field: 0, or its array's length
        # the constructor's argument i is wire field orders[i]: (start, length) in the unpacked tuple
        lengths = list(cls.lengths)
        starts = [sum(lengths[:k]) for k in range(len(lengths))]
        self.ctor = tuple((starts[o], lengths[o] if cls.array_lengths[o] else 0) for o in cls.orders)
        # wire field k is the constructor's argument wire_args[k]
        self.wire_args = tuple(sorted(range(len(cls.orders)), key=lambda i: cls.orders[i]))
        # the constructor's arguments in wire order, picked in C (itemgetter of one index gives a value, not a tuple)
        self.wire = operator.itemgetter(*self.wire_args) if len(self.wire_args) > 1 else \
            (lambda a, _k=self.wire_args[0]: (a[_k],))
        self.defaults = tuple(cls.__init__.__defaults__ or ())          # the extension fields' defaults

    def payload(self, msg: Any) -> bytes:
        """The packed payload of a message object."""
        vals = self.fields(msg)
        return self._pack(vals if isinstance(vals, tuple) else (vals,))      # a message of one field: a value

    def payload_of(self, args: tuple[Any, ...]) -> bytes:
        """The packed payload of the message the constructor would build from `args`, without building it."""
        missing = len(self.wire_args) - len(args)
        if missing > 0:                                      # extension fields left at their defaults
            if missing > len(self.defaults):
                raise TypeError(f"{self.cls.__name__} has {len(self.wire_args)} fields, {len(args)} given")
            args = args + self.defaults[len(self.defaults) - missing:]
        if not self.arrays:
            return bytes(self.unpacker.pack(*self.wire(args)))
        return self._pack(self.wire(args))

    def _pack(self, vals: Sequence[Any]) -> bytes:
        """The fields in wire order packed, an array's first `length` elements in its place."""
        if self.arrays:
            flat: list[Any] = []
            for v, n in zip(vals, self.lengths, strict=True):
                if n:
                    flat.extend(v[:n])
                else:
                    flat.append(v)
            vals = flat
        return bytes(self.unpacker.pack(*vals))

    def message(self, t: tuple[Any, ...]) -> Any:
        if not self.arrays:
            return self.cls(*[t[s] for s, _ in self.ctor])
        return self.cls(*[list(t[s:s + n]) if n else t[s] for s, n in self.ctor])


def _numeric(cls: Any) -> bool:
    fmt = cls.unpacker.format
    return "s" not in (fmt if isinstance(fmt, str) else fmt.decode())


_SPECS: dict[int, _Spec] = {mid: _Spec(cls) for mid, cls in M.mavlink_map.items() if _numeric(cls)}
_SENDS: dict[type, _Spec] = {s.cls: s for s in _SPECS.values()}


class FastMAVLink(M.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink; unsigned MAVLink 2 frames of numeric messages take the direct path both ways."""

    seq: int           # pymavlink's own attributes, declared for the type checker

    def _fast(self) -> bool:
        sg = self.signing
        return _AVAILABLE and sg.secret_key is None and not sg.sign_outgoing and self.callback is None \
            and self.send_callback is None

    def send(self, mavmsg: Any, force_mavlink1: bool = False) -> None:
        spec = _SENDS.get(type(mavmsg))
        if spec is None or force_mavlink1 or not self._fast():
            super().send(mavmsg, force_mavlink1=force_mavlink1)
            return
        mavmsg._msgbuf = bytearray(self._frame(spec, spec.payload(mavmsg)))

    def send_fields(self, cls: Any, *args: Any) -> None:
        """Send the message `cls(*args)` would be, without building it where the direct path takes it (the
        streams a simulated autopilot sends every state period); otherwise built and sent as by send()."""
        spec = _SENDS.get(cls)
        if spec is None or not self._fast():
            self.send(cls(*args))
            return
        self._frame(spec, spec.payload_of(args))

    def _frame(self, spec: _Spec, payload: bytes) -> bytes:
        """An unsigned MAVLink 2 frame of `payload`, written out; returns it."""
        n = len(payload.rstrip(b"\0")) or 1          # MAVLink 2 drops the payload's trailing zeros (keeps one byte)
        mid, seq = spec.msgid, self.seq
        body = _HEADER.pack(_V2, n, 0, 0, seq, self.srcSystem, self.srcComponent, mid & 0xFFFF, mid >> 16) \
            + payload[:n]
        buf = body + _CRC.pack(_mcrf4xx(body[1:] + spec.crc_extra, 0xFFFF))
        self.file.write(buf)
        self.seq = (seq + 1) % 256
        self.total_packets_sent += 1
        self.total_bytes_sent += len(buf)
        return buf

    def parse_buffer(self, s: Any) -> list[Any] | None:
        """A datagram of whole unsigned MAVLink 2 frames of numeric messages, decoded directly; anything
        else (or a parser holding part of a frame) goes through pymavlink's parser."""
        if self.buf_len() or not s or not self._fast():
            return super().parse_buffer(s)  # type: ignore[no-any-return]
        buf = bytes(s)
        frames: list[tuple[_Spec, int, int, int, int, int]] = []
        i, end = 0, len(buf)
        while i < end:
            if end - i < 12 or buf[i] != _V2 or buf[i + 2]:   # not a v2 frame, or flags (signed) set
                return super().parse_buffer(s)  # type: ignore[no-any-return]
            plen = buf[i + 1]
            stop = i + 12 + plen
            spec = _SPECS.get(buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16)
            if spec is None or stop > end or _mcrf4xx(buf[i + 1:stop - 2] + spec.crc_extra, 0xFFFF) != \
                    buf[stop - 2] | buf[stop - 1] << 8:
                return super().parse_buffer(s)  # type: ignore[no-any-return]
            frames.append((spec, i, plen, stop, buf[i + 3], buf[i + 4]))
            i = stop
        out = []
        for spec, i, plen, stop, compat, seq in frames:
            payload = buf[i + 10:i + 10 + plen]
            if plen < spec.size:
                payload += bytes(spec.size - plen)
            m = spec.message(spec.unpacker.unpack(payload[:spec.size]))
            m._signed = False
            m._msgbuf = bytearray(buf[i:stop])
            m._payload = bytearray(buf[i + 6:stop - 2])
            m._crc = buf[stop - 2] | buf[stop - 1] << 8
            m._header = M.MAVLink_header(spec.msgid, 0, compat, plen, seq, buf[i + 5], buf[i + 6])
            out.append(m)
        self.total_bytes_received += end
        self.total_packets_received += len(out)
        return out


def datagrams(frames: list[bytes], max_bytes: int) -> list[bytes]:
    """Frames joined, in order, into as few datagrams of at most `max_bytes` as they fit in (a frame longer
    than that goes alone): MAVLink over UDP carries several frames a datagram, as PX4 packs its own."""
    out: list[bytes] = []
    batch: list[bytes] = []
    size = 0
    for f in frames:
        if batch and size + len(f) > max_bytes:
            out.append(b"".join(batch))
            batch, size = [], 0
        batch.append(f)
        size += len(f)
    if batch:
        out.append(b"".join(batch))
    return out
