"""MAVLink 2 signing: key files, spec timestamps, refusal of unsigned / forged / replayed frames, and a
signed service flying a signed bridge while an unsigned attacker changes nothing."""

from __future__ import annotations

import asyncio
import itertools
import logging
import os
import socket
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ConfigError, load_service_config
from companion.core import signing
from companion.mavlink.link import MavlinkLink
from companion.service import Phase, Reason, Service
from hil_bridge.config import BridgeConfig
from hil_bridge.config import ConfigError as BridgeConfigError
from hil_bridge.modes import Mode
from tests.bridge_helpers import running_bridge

KEY = bytes(range(1, 33))


def _key_file(tmp_path: Path, content: bytes = KEY, mode: int = 0o600) -> Path:
    p = tmp_path / "mavlink.key"
    p.write_bytes(content)
    p.chmod(mode)
    return p


def _hb() -> M.MAVLink_heartbeat_message:
    return M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3)


def _pair(key_rx: bytes | None = KEY) -> tuple[signing.SignedMAVLink, signing.SignedMAVLink]:
    return signing.new_mav(None, 1, 1, KEY), signing.new_mav(None, 1, 196, key_rx)


def _parse(rx: signing.SignedMAVLink, frame: bytes) -> list[str]:
    return [m.get_type() for m in rx.parse_buffer(frame) or [] if m.get_type() != "BAD_DATA"]


def test_key_files_raw_or_hex_and_errors_name_the_field_never_the_key(tmp_path: Path,
                                                                      caplog: pytest.LogCaptureFixture) -> None:
    assert signing.load_key(_key_file(tmp_path)) == KEY
    assert signing.load_key(_key_file(tmp_path, KEY.hex().encode() + b"\n")) == KEY
    for bad in (b"short", KEY + b"x", b"zz" * 32, bytes(32)):
        with pytest.raises(ValueError, match=r"mavlink\.signing_key_file") as err:
            signing.load_key(_key_file(tmp_path, bad), "mavlink.signing_key_file")
        assert KEY.hex() not in str(err.value) and "zz" not in str(err.value)
    with pytest.raises(ValueError, match="cannot read"):
        signing.load_key(tmp_path / "missing.key")
    with caplog.at_level(logging.WARNING, logger="companion.signing"):
        signing.load_key(_key_file(tmp_path, mode=0o644))
    assert "chmod 600" in caplog.text and KEY.hex() not in caplog.text
    p = _key_file(tmp_path)
    link = MavlinkLink("udpout:127.0.0.1:9", 1, 196, signing_key=KEY)
    try:
        assert KEY.hex() not in repr(link) and str(KEY) not in repr(link)
    finally:
        link.close()
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[mavlink]\nsigning_key_file = "{tmp_path}/nope"\n[log]\npath = "{tmp_path}/f.jsonl"\n')
    with pytest.raises(ConfigError, match=r"mavlink\.signing_key_file"):
        load_service_config(bad)
    with pytest.raises(BridgeConfigError, match="signing_key_file"):
        BridgeConfig(ground_truth=None, signing_key_file=str(tmp_path / "nope")).validate()
    cfg = BridgeConfig(ground_truth=None, signing_key_file=str(p)).validate()
    assert all(lk.signing_key_file == str(p) for lk in cfg.links)


def test_timestamps_follow_the_spec_and_stay_monotonic() -> None:
    assert signing.spec_timestamp(1_420_070_400 + 1.5) == 150_000           # 10 us units since 2015-01-01 UTC
    tx, rx = _pair()
    stamps = []
    for _ in range(5):
        frame = _hb().pack(tx)
        tx.seq = (tx.seq + 1) % 256
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
        assert frame[2] & M.MAVLINK_IFLAG_SIGNED and _parse(rx, frame) == ["HEARTBEAT"]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    now = signing.spec_timestamp()
    assert abs(stamps[0] - now) < 5 * signing.TICKS_PER_S                   # the clock, not a counter from 0


class _Buf:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.frames.append(bytes(b))


def test_each_frame_sent_is_stamped_no_earlier_than_the_clock() -> None:
    """pymavlink adds 1 per frame; a long-running link would lag the clock and a restarted peer refuse it."""
    out = _Buf()
    tx = signing.new_mav(out, 1, 1, KEY)
    tx.signing.timestamp = signing.spec_timestamp() - 3600 * signing.TICKS_PER_S      # an hour behind
    tx.send(_hb())
    ts = int.from_bytes(out.frames[-1][-12:-6], "little")
    assert ts >= signing.spec_timestamp() - signing.TICKS_PER_S
    fresh = signing.new_mav(None, 1, 196, KEY)                                        # a peer that restarted
    assert _parse(fresh, out.frames[-1]) == ["HEARTBEAT"]


def test_unsigned_forged_replayed_and_old_frames_are_refused_and_counted() -> None:
    tx, rx = _pair()
    plain = M.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = _hb().pack(plain, force_mavlink1=True)
    assert _parse(rx, _hb().pack(plain)) == [] and _parse(rx, v1) == []
    good = _hb().pack(tx)
    assert _parse(rx, good) == ["HEARTBEAT"]
    assert _parse(rx, good) == []                                   # replayed
    wrong = signing.new_mav(None, 1, 1, bytes(range(2, 34)))
    assert _parse(rx, _hb().pack(wrong)) == []                      # another key
    for at in (12, -1):                                             # the payload (CRC fails), the signature
        tampered = bytearray(_hb().pack(tx))
        tampered[at] ^= 1
        assert _parse(rx, bytes(tampered)) == []
    c = signing.counts(rx)
    assert (c.good, c.unsigned, c.bad_signature) == (1, 2, 3)
    old = signing.new_mav(None, 1, 2, KEY)
    old.signing.timestamp = signing.spec_timestamp() - 120 * signing.TICKS_PER_S
    assert _parse(rx, _hb().pack(old)) == []                        # a new stream two minutes behind


def test_a_forged_far_future_stamp_cannot_lock_the_real_sender_out() -> None:
    """pymavlink stores a stream's timestamp before checking the signature; we check first."""
    tx, rx = _pair()
    frame = bytearray(_hb().pack(tx))
    forged = frame[:-12] + (2 ** 48 - 1).to_bytes(6, "little") + bytes(6)       # the real stream id, junk signature
    stock = M.MAVLink(None, srcSystem=1, srcComponent=196)
    stock.signing.secret_key = KEY
    stock.robust_parsing = True
    for parser in (rx, stock):
        parser.parse_buffer(bytes(forged))
    nxt = _hb().pack(tx)
    assert _parse(rx, nxt) == ["HEARTBEAT"]
    assert [m.get_type() for m in stock.parse_buffer(nxt) or []] == ["BAD_DATA"]   # pymavlink's own is locked out


def test_the_stream_table_is_bounded() -> None:
    rx = signing.new_mav(None, 1, 196, KEY)
    for sysid in range(1, 255):
        for comp in (1, 2):
            _parse(rx, _hb().pack(signing.new_mav(None, sysid, comp, KEY)))
    assert len(rx.signing.stream_timestamps) == signing.MAX_STREAMS


def test_only_a_signed_heartbeat_takes_a_signed_link_over() -> None:
    link = MavlinkLink(f"udpin:127.0.0.1:{_port()}", 1, 196, signing_key=KEY)
    try:
        plain = M.MAVLink(None, srcSystem=1, srcComponent=1)
        assert link.accept_datagram(_hb().pack(plain), ("127.0.0.1", 40001), 0.0) == []
        assert link.counters().peer is None and link.counters().signing.unsigned == 1
        tx = signing.new_mav(None, 1, 1, KEY)
        assert len(link.accept_datagram(_hb().pack(tx), ("127.0.0.1", 40002), 0.1)) == 1
        assert link.counters().peer == ("127.0.0.1", 40002)
    finally:
        link.close()


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _signed_flight(port: int, bridge, key_file: Path, tmp_path: Path) -> dict[str, int]:  # type: ignore[no-untyped-def]
    cfg = load_service_config(None, goal_m=(0.0, 5.0, 1.0), **{
        "mavlink.url": f"udpin:127.0.0.1:{port}", "mavlink.signing_key_file": str(key_file), "engage.auto": True,
        "planner.preset": "sensed-apf-cc", "log.path": str(tmp_path / "flight.jsonl")})
    link = await asyncio.to_thread(MavlinkLink.from_config, cfg.mavlink, cfg.failsafe.link_timeout_s)
    svc = await Service.create(cfg, link)
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    loop = asyncio.get_running_loop()
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    try:
        end = loop.time() + 30
        while not (svc.phase is Phase.ENGAGED and svc.reason is Reason.OK and bridge.physics.state().pos_m[1] > 0.5):
            assert loop.time() < end, f"not engaged: phase {svc.phase}, reason {svc.reason}"
            await asyncio.sleep(0.01)
        blink = bridge.face.links[0]
        before = {"bridge_unsigned": blink.signing_counts().unsigned}
        evil = M.MAVLink(None, srcSystem=1, srcComponent=1)             # poses as the autopilot, unsigned
        gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
        frames_to_bridge = [M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0,
                                                           0, 0, 0).pack(gcs),
                            M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, *[0.0] * 7).pack(gcs),
                            M.MAVLink_set_position_target_local_ned_message(
                                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 50, 50, -20, *[0] * 8).pack(gcs)]
        hold_mode = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, (4 << 16) | (3 << 24), 4, 3).pack(evil)
        bridge_addr = ("127.0.0.1", blink.cfg.local_port)
        for _ in range(20):
            for f in frames_to_bridge:
                attacker.sendto(f, bridge_addr)
            attacker.sendto(hold_mode, ("127.0.0.1", port))
            await asyncio.sleep(0.01)
        t_end = loop.time() + 5
        while blink.signing_counts().unsigned - before["bridge_unsigned"] < 60:
            assert loop.time() < t_end, "the bridge never saw the attack"
            await asyncio.sleep(0.01)
        y0 = float(bridge.physics.state().pos_m[1])
        t_end = loop.time() + 10
        while float(bridge.physics.state().pos_m[1]) < y0 + 0.3:          # the signed flight goes on
            assert loop.time() < t_end, "the signed flight stopped"
            await asyncio.sleep(0.02)
        return {"bridge_refused": blink.signing_counts().unsigned - before["bridge_unsigned"],
                "bridge_good": blink.signing_counts().good,
                "svc_strangers": link.counters().strangers, "svc_good": link.counters().signing.good,
                "armed": int(bridge.autopilot.armed), "offboard": int(bridge.autopilot.mode is Mode.OFFBOARD),
                "svc_offboard": int(svc.view.offboard), "phase_engaged": int(svc.phase is Phase.ENGAGED)}
    finally:
        attacker.close()
        stop.set()
        await task


@pytest.mark.slow
def test_a_signed_service_flies_a_signed_bridge_and_an_unsigned_attacker_changes_nothing(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path, os.urandom(32))
    with running_bridge(scenario="single-static", params=(("MIS_TAKEOFF_ALT", 1.0),),
                        signing_key_file=str(key_file)) as (bridge, port):
        out = asyncio.run(_signed_flight(port, bridge, key_file, tmp_path))
    assert out["bridge_refused"] >= 60 and out["bridge_good"] > 100, out
    assert out["svc_strangers"] >= 20 and out["svc_good"] > 100, out
    assert out["armed"] == out["offboard"] == out["svc_offboard"] == out["phase_engaged"] == 1, out
