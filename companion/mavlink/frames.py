"""Frames of message ids the dialect does not know, their header read back from their bytes.

PX4 streams some ids of its own (410, 411, 436, 380, 8 with ardupilotmega) that cannot be decoded nor their
CRC checked (that needs the message's CRC extra), and pymavlink hands them over with a blank header, system
0, component 0 (MAVLink_unknown, or BAD_DATA in versions that refuse them). Their header is still in the
frame's bytes: `unknown_header` reads it, and the link puts it back on the message (`known_source`), so the
service can tell the autopilot's own frames from a stranger's. With signing on, such a frame is kept only
with a verified signature (pymavlink checks none before it gives up on the id), else it is a bad frame.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

_UNKNOWN_ID = "unknown MAVLink message ID"       # how pymavlink versions that refuse an id say why


def _raw_frame(msg: Any) -> bytes | None:
    """The frame's bytes of a message pymavlink left undecoded for its id, None for any other."""
    mtype = msg.get_type()
    if mtype.startswith("UNKNOWN_") or (mtype == "BAD_DATA" and str(getattr(msg, "reason", "")).startswith(
            _UNKNOWN_ID)):
        data = getattr(msg, "data", None)
        return bytes(data) if isinstance(data, bytes | bytearray) else None
    return None


def unknown_header(msg: Any) -> tuple[int, int, int] | None:
    """(system, component, message id) from the header bytes of a frame whose message id the dialect does
    not know (see the module's docstring); None for a decoded message or bytes that are no frame header."""
    buf = _raw_frame(msg)
    if buf is None:
        return None
    if len(buf) >= 10 and buf[0] == M.PROTOCOL_MARKER_V2:
        return buf[5], buf[6], buf[7] | buf[8] << 8 | buf[9] << 16
    if len(buf) >= 6 and buf[0] == M.PROTOCOL_MARKER_V1:
        return buf[3], buf[4], buf[5]
    return None


def known_source(rx: Any, msg: Any) -> Any | None:
    """msg, where pymavlink did not know its id with its header put back from the frame's bytes (kept
    only when signing is off or its signature verifies, by `rx`: the link's receiving parser); None for a
    bad frame."""
    if msg is None:
        return None
    head = unknown_header(msg)
    if head is None:
        return None if msg.get_type() == "BAD_DATA" else msg
    buf = _raw_frame(msg)
    assert buf is not None
    if rx.signing.secret_key is not None:
        signed = buf[0] == M.PROTOCOL_MARKER_V2 and buf[2] & M.MAVLINK_IFLAG_SIGNED \
            and len(buf) >= M.HEADER_LEN_V2 + 2 + M.MAVLINK_SIGNATURE_BLOCK_LEN
        if not (signed and rx.check_signature(bytearray(buf), head[0], head[1])):
            return None
    unknown = msg if msg.get_type().startswith("UNKNOWN_") else M.MAVLink_unknown(head[2], bytearray(buf))
    v2 = buf[0] == M.PROTOCOL_MARKER_V2
    unknown._header = M.MAVLink_header(head[2], buf[2] if v2 else 0, buf[3] if v2 else 0, buf[1],
                                       buf[4] if v2 else buf[2], head[0], head[1])
    return unknown
