"""A lockstep fleet's peers by stamp: every tick sees each peer's state of the tick before, however early or
late Zenoh delivers it (companion.service.peers.PeerInbox), and a service named its peers starts only once
their sessions hear it (ZenohTelemetry.wait_for_peers)."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import pytest

from companion.config import ConfigError, load_service_config
from companion.core.wire import PeerState
from companion.planning.reciprocal import ReciprocalConfig
from companion.service.peers import PeerInbox, PeerTable
from tests.bridge_helpers import free_tcp_port

TICK_MS = 20
TICKS = 12


def _state(name: str, ms: int) -> PeerState:
    """Peer `name`'s share at its tick at ms: its position says which tick sent it."""
    return PeerState(ms / 1000.0, (float(ms), float(len(name)), 1.0), (1.0, 0.0, 0.0), 0.2, True)


def _fly(late: bool) -> list[tuple[int, dict[str, float]]]:
    """What each of our ticks saw of peers b and c, ticking on the same steps: (tick ms, {peer: heard stamp})."""
    inbox = PeerInbox(expected=("b", "c"), wait_s=10.0)
    table = PeerTable("a", ReciprocalConfig(), 0.3)
    table.inbox = inbox
    msgs = [(n, _state(n, ms)) for ms in range(0, TICKS * TICK_MS, TICK_MS) for n in ("b", "c")]
    feeder = None
    if late:      # Zenoh behind the MAVLink stream: each tick's peers' states only once it waits for them
        def feed() -> None:
            end = time.monotonic() + 10.0
            for k in range(TICKS - 1):
                while not (inbox.waiting and inbox.waits == k + 1):
                    assert time.monotonic() < end, f"tick {k + 1} never waited for its peers"
                for m in msgs[2 * k:2 * k + 2]:
                    inbox.put(*m)
        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
    else:         # Zenoh ahead: the peers ran ahead, everything is in before our first tick
        for m in msgs:
            inbox.put(*m)
    seen = []
    for ms in range(0, TICKS * TICK_MS, TICK_MS):      # the service's order: sync, tick, answered
        table.sync()
        seen.append((ms, {n: h.t_s for n, h in table.heard.items()}))
        table.answered(ms / 1000.0)
    if feeder is not None:
        feeder.join(5.0)
        assert not feeder.is_alive()
    assert inbox.late == 0 and inbox.waits == (TICKS - 1 if late else 0)
    return seen


def test_a_tick_sees_each_peers_state_of_the_tick_before_however_zenoh_delivers_them() -> None:
    early, late = _fly(late=False), _fly(late=True)
    assert early == late
    assert early[0] == (0, {})                                  # nothing is stamped before the first tick
    for ms, heard in early[1:]:
        assert heard == {"b": (ms - TICK_MS) / 1000.0, "c": (ms - TICK_MS) / 1000.0}


def test_a_peer_that_stops_is_waited_for_once_and_again_once_it_is_back() -> None:
    inbox = PeerInbox(expected=("b",), wait_s=0.01)
    inbox.put("b", _state("b", 0))
    assert [m[1].t_s for m in inbox.take(0.0)] == [0.0] and inbox.waits == 0
    assert inbox.take(0.02) == [] and (inbox.waits, inbox.late) == (1, 1) and inbox.stalled == {"b"}
    assert inbox.take(0.04) == [] and inbox.waits == 1          # not waited for again while it is silent
    inbox.put("b", _state("b", 60))                             # back: it is waited for again
    assert inbox.stalled == frozenset()
    assert [m[1].t_s for m in inbox.take(0.08)] == [0.06] and (inbox.waits, inbox.late) == (2, 2)


def test_a_peer_whose_session_closes_is_not_waited_for_even_by_a_take_waiting_now() -> None:
    inbox = PeerInbox(expected=("b", "c"), wait_s=10.0)
    inbox.put("c", _state("c", 20))

    def close_b() -> None:
        end = time.monotonic() + 10.0
        while not inbox.waiting:
            assert time.monotonic() < end, "the take never waited for b"
        inbox.gone("b")

    closer = threading.Thread(target=close_b, daemon=True)
    closer.start()
    got = inbox.take(0.02)                      # waits for b (c's is in) until b is gone, not for 10 s
    closer.join(5.0)
    assert [n for n, _ in got] == ["c"] and (inbox.waits, inbox.late) == (1, 0) and "b" not in inbox.newest
    inbox.back("b")                             # its token is back: its next message makes it expected again
    inbox.put("b", _state("b", 40))
    assert "b" in inbox.newest


def test_messages_after_the_last_answered_tick_wait_and_a_new_bridge_starts_afresh() -> None:
    table = PeerTable("a", ReciprocalConfig(), 0.3)
    table.inbox = PeerInbox(wait_s=0.01)
    for ms in (0, 20, 40):
        table.inbox.put("b", _state("b", ms))
    table.sync()
    assert not table.heard                                      # no tick answered yet: nothing counts
    table.answered(0.02)
    table.sync()
    assert table.heard["b"].t_s == 0.02 and table.heard["b"].state.pos_m[0] == 20.0
    table.answered(10.0)
    table.restart(0.0)                                          # a new bridge: its first tick takes nothing
    assert not table.heard
    table.inbox.put("b", _state("b", 10_020))                   # the old run's, still on its way: dropped
    table.inbox.put("b", _state("b", 0))                        # the new run's first
    table.sync()
    assert not table.heard and table.inbox.waits == 0
    table.answered(0.0)
    table.sync()
    assert table.heard["b"].t_s == 0.0 and table.inbox.newest["b"] == 0.0


def test_a_gone_peers_last_message_does_not_make_it_expected_until_its_token_is_back() -> None:
    inbox = PeerInbox(expected=("b",), wait_s=0.01)
    inbox.gone("b")
    inbox.put("b", _state("b", 20))                             # sent before it stopped, delivered after
    assert "b" not in inbox.newest and [n for n, _ in inbox.take(0.04)] == ["b"] and inbox.waits == 0
    inbox.back("b")
    inbox.put("b", _state("b", 60))
    assert inbox.newest["b"] == 0.06


async def _hold_share(tmp_path: Path) -> list[tuple[float, bool]]:
    from pymavlink.dialects.v20 import ardupilotmega as M

    from companion.mavlink.fake import FakeLink
    from companion.service import Service

    cfg = load_service_config(None, lockstep=True, vehicle="a", goal_m=(0.0, 5.0, 1.0), **{
        "log.path": str(tmp_path / "a.jsonl"), "telemetry.enabled": True, "fleet.enabled": True,
        "telemetry.listen": (f"tcp/127.0.0.1:{free_tcp_port()}",), "telemetry.connect": ()})
    link = FakeLink()
    svc = await Service.create(cfg, link)
    shared: list[tuple[float, bool]] = []
    svc.recorder.share = lambda t, st, pos, intent, r, yields: shared.append((t, yields))  # type: ignore[method-assign]
    try:
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        for ms in (20, 40):           # states before any autopilot HEARTBEAT: the ticks plan nothing
            link.feed(M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0, 0, 0).pack(enc))
        return shared
    finally:
        svc.close()


def test_a_lockstep_fleet_tick_that_plans_nothing_still_shares_where_it_holds(tmp_path: Path) -> None:
    """Its peers wait for its state of every tick: one that plans nothing (no autopilot heard yet, a failed
    tick) shares a hold, so none of them sits out the wait."""
    assert asyncio.run(_hold_share(tmp_path)) == [(0.02, False), (0.04, False)]


def test_fleet_peers_are_checked_by_name() -> None:
    base = {"telemetry.enabled": True, "fleet.enabled": True}
    assert load_service_config(None, vehicle="a", **base, **{"fleet.peers": ("b", "c")}).fleet.peers == ("b", "c")
    for bad in (("b", "b"), ("a",), ("x/y",), ("",), ("*",)):
        with pytest.raises(ConfigError, match=r"fleet\.peers"):
            load_service_config(None, vehicle="a", **base, **{"fleet.peers": bad})


async def _sessions() -> dict[str, object]:
    from companion.core.state import VehicleState
    from companion.telemetry.zenoh_link import TelemetryConfig, ZenohTelemetry

    port = free_tcp_port()
    loop = asyncio.get_running_loop()
    inbox = PeerInbox(expected=("b",), wait_s=10.0)

    def open_one(name: str, listen: tuple[str, ...], connect: tuple[str, ...], peers: PeerInbox | None
                 ) -> ZenohTelemetry:
        return ZenohTelemetry(TelemetryConfig(True, listen=listen, connect=connect), name, loop, lambda g: None,
                              lambda i: None, lambda w: None, lambda n, s: None, None, peers)

    a = await asyncio.to_thread(open_one, "a", (f"tcp/127.0.0.1:{port}",), (), inbox)
    try:
        alone = await asyncio.to_thread(a.wait_for_peers, ("b",), 0.2)
        b = await asyncio.to_thread(open_one, "b", (), (f"tcp/127.0.0.1:{port}",), None)
        try:
            missing_b = await asyncio.to_thread(b.wait_for_peers, ("a",), 10.0)
            # b's first message, sent the moment it has seen a, reaches a (a waits for it: b is expected)
            b.share(VehicleState.at((1.0, 2.0, 1.0)), PeerState(0.0, (1.0, 2.0, 1.0), (0.5, 0.0, 0.0), 0.2, True))
            first = await asyncio.to_thread(inbox.take, 0.0)
            missing_a = await asyncio.to_thread(a.wait_for_peers, ("b",), 10.0)
        finally:
            b.close()
        # b's session closed: a take waiting for b's next state ends (its token went), it does not run out
        after_close = await asyncio.to_thread(inbox.take, 1.0)
        return {"alone": alone, "missing_b": missing_b, "missing_a": missing_a, "first": first,
                "late": inbox.late, "after_close": after_close, "b_expected": "b" in inbox.newest}
    finally:
        a.close()


@pytest.mark.slow
def test_a_service_that_has_seen_its_peer_reaches_it_with_its_first_message() -> None:
    got = asyncio.run(_sessions())
    assert got["alone"] == ["b"]                                 # nobody up: b is named missing after the wait
    assert got["missing_b"] == [] and got["missing_a"] == [] and got["late"] == 0
    assert got["after_close"] == [] and not got["b_expected"]
    first = got["first"]
    assert isinstance(first, list) and [(n, s.pos_m) for n, s in first] == [("b", (1.0, 2.0, 1.0))]


def test_the_sitl_fleet_runner_names_a_stall_in_the_measured_flight_only(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from companion.eval.fleet_sitl import _warn_stalls
    from companion.service.peers import STALL_WARNING

    log = tmp_path / "service_v0.log"
    log.write_text(f"x WARNING companion: {STALL_WARNING} ['v1'] for the tick at t=12.500 within 5.0 s; ...\n")
    _warn_stalls([log], end_s=11.9)                      # at shutdown, after the last arrival: nothing to say
    assert capsys.readouterr().err == ""
    _warn_stalls([log], end_s=13.0)                      # during the flight: the flight may not repeat
    assert "may differ from another run" in capsys.readouterr().err
