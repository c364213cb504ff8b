"""MAVLink 2 message signing, shared by the service and the bridge.

A link with a key signs every frame it sends and refuses every frame that is unsigned, MAVLink 1,
badly signed or replayed. Timestamps follow the MAVLink signing spec: 10 microsecond units since
2015-01-01 00:00 UTC, one stream per (link id, system, component), strictly increasing; a stream
first heard more than a minute behind our own time is refused.

pymavlink's parser has the machinery; `SignedMAVLink` fixes two things in it: it records a
stream's timestamp before checking the signature (so one forged frame with a far-future timestamp
would lock the real sender out, and forged stream ids would grow the table without bound), and it
only adds 1 per frame sent (so after a long run its timestamps lag the clock and a peer that
restarts refuses them as an old stream). Here the signature is checked first, only verified frames
touch the stream table (capped), and each frame sent is stamped no earlier than the clock.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.core.mavfast import FastMAVLink

log = logging.getLogger("companion.signing")

SIGNING_EPOCH_UNIX_S = 1_420_070_400      # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000                     # 10 us units
NEW_STREAM_BEHIND_TICKS = 60 * TICKS_PER_S
MAX_STREAMS = 256                         # verified (link id, system, component) streams remembered
KEY_BYTES = 32


def spec_timestamp(unix_s: float | None = None) -> int:
    """The signing timestamp for a wall-clock time (default: now), in 10 us units since 2015."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


def load_key(path: str | Path, field: str = "signing_key_file", warn: bool = True) -> bytes:
    """The 32-byte secret from a key file: 32 raw bytes, or 64 hex digits (whitespace ignored).

    Errors name the field and the file, never the content; a file others can read is warned about.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
        mode = p.stat().st_mode
    except OSError as e:
        raise ValueError(f"{field}={str(path)!r}: cannot read the key file ({e.strerror or e})") from None
    if len(raw) == KEY_BYTES:
        key = raw
    else:
        text = b"".join(raw.split())
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            raise ValueError(f"{field}={str(path)!r}: the key file must hold 32 raw bytes or 64 hex digits "
                             f"(it holds {len(raw)} bytes)")
    if warn and mode & (stat.S_IROTH | stat.S_IWOTH):
        log.warning("%s=%r can be read by every user (mode %o): chmod 600 it", field, str(path), mode & 0o777)
    if key == bytes(KEY_BYTES):
        raise ValueError(f"{field}={str(path)!r}: an all-zero key means 'signing off' in MAVLink; use a random one")
    return key


@dataclass(frozen=True, slots=True)
class SigningCounts:
    """Frames the parser verified, and those it refused by why."""

    good: int
    bad_signature: int          # wrong key, tampered, or a replayed / too old timestamp
    unsigned: int               # no signature at all (or MAVLink 1)


class SignedMAVLink(FastMAVLink):
    """pymavlink's MAVLink with signing done as the spec says (see the module docstring); unsigned frames of
    numeric messages take companion.core.mavfast's direct path."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        s = self.signing
        assert s.secret_key is not None
        sig = hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(sig, bytes(msgbuf[-6:])):
            return False
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        key = (msgbuf[-13], srcSystem, srcComponent)
        last = s.stream_timestamps.get(key)
        if last is None:
            if timestamp + NEW_STREAM_BEHIND_TICKS < s.timestamp or len(s.stream_timestamps) >= MAX_STREAMS:
                return False
        elif timestamp <= last:
            return False                          # a replay, or frames out of order
        s.stream_timestamps[key] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True

    def send(self, mavmsg: Any, force_mavlink1: bool = False) -> None:
        if self.signing.sign_outgoing:
            self.signing.timestamp = max(self.signing.timestamp, spec_timestamp())
        super().send(mavmsg, force_mavlink1=force_mavlink1)


def enable(mav: Any, key: bytes, link_id: int = 0) -> None:
    """Sign what `mav` sends and refuse what it parses unless verified (a SignedMAVLink)."""
    if not isinstance(mav, SignedMAVLink):
        raise TypeError("signing needs a companion.core.signing.SignedMAVLink parser")
    if len(key) != KEY_BYTES:
        raise ValueError(f"a MAVLink signing key is {KEY_BYTES} bytes, not {len(key)}")
    s = mav.signing
    s.secret_key = key
    s.link_id = link_id & 0xFF
    s.sign_outgoing = True
    s.timestamp = spec_timestamp()
    s.allow_unsigned_callback = _refuse          # counted in reject_count (pymavlink counts nothing without it)


def _refuse(mav: Any, msg_id: int) -> bool:
    return False


def counts(mav: Any) -> SigningCounts:
    """What the parser of `mav` verified and refused so far (all zero without a key)."""
    s = mav.signing
    return SigningCounts(good=s.goodsig_count, bad_signature=s.badsig_count,
                         unsigned=max(0, s.reject_count - s.badsig_count))


def new_mav(file: Any, system_id: int, component_id: int, key: bytes | None, link_id: int = 0) -> SignedMAVLink:
    """A robust-parsing MAVLink 2 encoder/parser writing to `file`, signing with `key` when one is given."""
    mav = SignedMAVLink(file, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    if key is not None:
        enable(mav, key, link_id)
    return mav
