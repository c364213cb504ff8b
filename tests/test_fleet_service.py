"""A fleet's services: the shared state message, the peer table (frames, staleness, the scan's copy of a
peer), the [fleet] config, two services hearing each other over Zenoh, and a SITL fleet flight."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ConfigError, load_service_config
from companion.core.state import Obstacles
from companion.core.wire import PeerState, vehicle_of_key
from companion.mavlink.fake import FakeLink
from companion.planning.reciprocal import ReciprocalConfig
from companion.service import Service
from companion.service.peers import MAX_PEERS, PeerTable
from tests.bridge_helpers import free_tcp_port

finite = st.floats(-1e3, 1e3, allow_nan=False)


def _peer(pos=(0.0, 0.0, 1.0), intent=(0.0, 0.0, 0.0), r=0.2, yields=True, t=0.0) -> PeerState:
    return PeerState(t, pos, intent, r, yields)


def test_the_state_message_round_trips_and_each_bad_field_is_named() -> None:
    p = _peer((1.0, 2.0, 3.0), (0.5, -0.5, 0.0))
    assert PeerState.decode(json.dumps({**p.as_dict(), "vel_mps": [0, 0, 0], "yaw_rad": 0.1}).encode()) == p
    good = p.as_dict()
    for field, bad in (("pos_m", [1, 2]), ("pos_m", [1, float("nan"), 3]), ("intent_mps", [99.0, 0, 0]),
                       ("radius_m", 0.0), ("radius_m", True), ("yields", "yes"), ("t_s", float("inf"))):
        with pytest.raises(ValueError, match=field):
            PeerState.decode(json.dumps({**good, field: bad}).encode())
    for junk in (b"\xff\x00", b"[1, 2]", b"not json"):
        with pytest.raises(ValueError, match="peer state"):
            PeerState.decode(junk)
    assert vehicle_of_key("companion/v3/state") == "v3"
    assert vehicle_of_key("companion/v3/goal") is None and vehicle_of_key("companion//state") is None


@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite))
def test_a_position_shared_in_the_fleet_frame_comes_back_in_each_vehicles_own(origin_a, local_a) -> None:
    """A tells the fleet where it is; B, whose frame lies elsewhere, hears it in B's frame: the same place."""
    origin_b = (origin_a[1], origin_a[0], 0.0)
    a = PeerTable("a", ReciprocalConfig(), 0.3, origin_a)
    b = PeerTable("b", ReciprocalConfig(), 0.3, origin_b)
    b.hear("a", _peer(a.to_fleet(np.array(local_a))), 0.0)
    got = np.array(b.heard["a"].state.pos_m)
    world = np.array(local_a) + np.array(origin_a)
    assert np.allclose(got + np.array(origin_b), world, atol=1e-9)


def test_own_messages_are_ignored_and_the_table_is_bounded() -> None:
    t = PeerTable("me", ReciprocalConfig(), 0.3)
    t.hear("me", _peer(), 0.0)
    assert not t.heard
    for k in range(MAX_PEERS + 5):
        t.hear(f"v{k}", _peer(), float(k))
    assert len(t.heard) == MAX_PEERS and "v0" not in t.heard and f"v{MAX_PEERS + 4}" in t.heard


def test_a_fresh_peer_replaces_its_scan_and_a_stale_one_is_left_to_the_scan() -> None:
    t = PeerTable("me", ReciprocalConfig(peer_timeout_s=0.5), 0.3)
    t.hear("other", _peer((3.0, 0.0, 1.0), (-1.0, 0.0, 0.0)), now_s=10.0)
    sensed = Obstacles(np.array([[3.05, 0.1, 1.0], [0.0, 5.0, 1.0]]), np.zeros((2, 3)), np.array([0.2, 0.3]),
                       np.array([1.5, 1.5]))
    kept, plan, limit, steer = t.split(sensed, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), 0.2,
                                       now_s=10.2)
    assert kept.pos_m.tolist() == [[0.0, 5.0, 1.0]]                      # the pole stays, the scanned peer goes
    assert len(plan) == 1 and len(limit) == 1
    assert limit.pos_m[0] == pytest.approx([2.8, 0.0, 1.0])              # carried 0.2 s along its intent
    assert plan.pos_m[0] == pytest.approx([2.5, 0.0, 1.0])               # the planner's: lookahead_s 0.3 further
    assert limit.vel_mps[0] == pytest.approx([-1.0, 0.0, 0.0])           # the limit sees what it will fly
    assert plan.vel_mps[0][0] > -1.0 and abs(plan.vel_mps[0][1]) > 0     # the planner sees it take its half
    assert steer is not None and steer(np.array([1.0, 0.0, 0.0]))[1] < 0     # head-on: it takes its share, right
    kept, plan, limit, steer = t.split(sensed, np.zeros(3), np.zeros(3), 0.2, now_s=10.6)   # silent for 0.6 s
    assert len(kept) == 2 and len(plan) == 0 and len(limit) == 0 and steer is None


def test_fleet_config_is_checked_by_name(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"fleet\.enabled"):
        load_service_config(None, **{"fleet.enabled": True})
    f = tmp_path / "c.toml"
    f.write_text('[telemetry]\nenabled = true\n[fleet]\nenabled = true\norigin_m = [3, 0, 0]\npeer_timeout_s = 0.3\n')
    cfg = load_service_config(str(f))
    assert cfg.fleet.origin_m == (3.0, 0.0, 0.0) and cfg.fleet.reciprocal().peer_timeout_s == 0.3
    for bad, field in (("origin_m = [3, 0]", r"fleet\.origin_m"), ("peer_timeout_s = 0", "peer_timeout_s"),
                       ("match_m = -1", r"fleet\.match_m"), ("peer_share = 2", "peer_share")):
        f.write_text(f"[telemetry]\nenabled = true\n[fleet]\n{bad}\n")
        with pytest.raises(ConfigError, match=field):
            load_service_config(str(f))


async def _two_services(tmp_path: Path) -> tuple[dict, dict]:
    port = free_tcp_port()
    svcs, links = [], []
    for name, origin, ep in (("a", (0.0, 0.0, 0.0), {"telemetry.listen": (f"tcp/127.0.0.1:{port}",),
                                                       "telemetry.connect": ()}),
                             ("b", (2.0, 0.0, 0.0), {"telemetry.connect": (f"tcp/127.0.0.1:{port}",)})):
        cfg = load_service_config(None, lockstep=True, vehicle=name, goal_m=(0.0, 5.0, 1.0), **{
            "log.path": str(tmp_path / f"{name}.jsonl"), "telemetry.enabled": True, "fleet.enabled": True,
            "fleet.origin_m": origin, **ep})
        link = FakeLink()
        svcs.append(await Service.create(cfg, link))
        links.append(link)
    loop = asyncio.get_running_loop()
    try:
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        for link in links:
            link.feed(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(enc))
        end = loop.time() + 10.0
        ms = 0
        while not all(("a" if s.cfg.vehicle == "b" else "b") in s.pilot.peers.heard for s in svcs):
            assert loop.time() < end, "the services never heard each other"
            ms += 20
            for k, link in enumerate(links):          # a at (0, 0, 1), b at (0, 1, 1), each in its own frame
                link.feed(M.MAVLink_local_position_ned_message(ms, float(k), 0.0, -1.0, 0, 0, 0).pack(enc))
            await asyncio.sleep(0.01)
        a, b = svcs
        return ({"heard": sorted(a.pilot.peers.heard), "b_at": list(a.pilot.peers.heard["b"].state.pos_m)},
                {"heard": sorted(b.pilot.peers.heard), "a_at": list(b.pilot.peers.heard["a"].state.pos_m)})
    finally:
        for s in svcs:
            s.close()


@pytest.mark.slow
def test_two_services_hear_each_other_over_zenoh_in_their_own_frames(tmp_path: Path) -> None:
    a, b = asyncio.run(_two_services(tmp_path))
    assert a["heard"] == ["b"] and b["heard"] == ["a"]
    # b's local (0, 1, 1) ENU is the fleet's (2, 1, 1); a's frame is the fleet's: b is at (2, 1, 1) for a
    assert a["b_at"] == pytest.approx([2.0, 1.0, 1.0])
    assert b["a_at"] == pytest.approx([-2.0, 0.0, 1.0])              # a at the fleet's (0, 0, 1): b's (-2, 0, 1)


@pytest.mark.slow
def test_a_sitl_fleet_sharing_swaps_without_collision_and_faster_than_scan_only(tmp_path: Path) -> None:
    """circle-swap-4 in SITL (one bridge, four services), shared and scan-only: within 2 x the straight line at
    cruise (10 s), with 25 % to spare. (The fast harness holds the fleet to 1.5 x; on the bridge's px4 profile
    the service brakes with PX4's own limits as read, a 0.66 s latency from MPC_XY_VEL_P_ACC, and the last
    half metre to a 0.1 m goal tolerance is PX4's position loop settling, MPC_XY_P 0.95 /s, about 3 s: the
    slowest vehicle arrives at 11.7 s.) Shared twice: each tick takes its peers' states by stamp
    (companion.service.peers), so the flight is the same to the bit however Zenoh's deliveries fall; before
    that it varied from run to run (7.0-8.6 s) and once failed here."""
    from companion.eval.fleet_sitl import fly_fleet_sitl

    shared = fly_fleet_sitl("circle-swap-4", "apf-cc", workdir=tmp_path / "shared").as_json("sitl")
    again = fly_fleet_sitl("circle-swap-4", "apf-cc", workdir=tmp_path / "again").as_json("sitl")
    assert again["makespan_s"] == shared["makespan_s"]
    for gt in (tmp_path / "shared").glob("ground_truth*.csv"):      # each runs on until every process stops
        one, two = gt.read_text().splitlines(), (tmp_path / "again" / gt.name).read_text().splitlines()
        n = min(len(one), len(two))
        assert n > 240 * 6 and one[:n] == two[:n], gt.name
    scanned = fly_fleet_sitl("circle-swap-4", "apf-cc", share=False, workdir=tmp_path / "scan").as_json("sitl")
    assert shared["all_reached"] and shared["collisions"] == 0
    assert shared["min_separation_m"] >= 0.6
    assert shared["makespan_s"] <= 1.25 * 2.0 * 6.0 / 1.2
    # scan-only is worse: it collides, misses a goal or arrives later. Which depends on the machine: each repeats its
    # own flight to the bit, but the README's machine passed 0.68 m apart where one without AVX-512 has two vehicles
    # touch (numpy picks some float64 kernels by CPU, the likely cause)
    assert (scanned["collisions"] > 0 or not scanned["all_reached"]
            or scanned["makespan_s"] > shared["makespan_s"]), scanned
    assert sorted(p.name for p in (tmp_path / "shared").glob("ground_truth*.csv")) == [
        "ground_truth.csv", "ground_truth_2.csv", "ground_truth_3.csv", "ground_truth_4.csv"]


def test_range_returns_off_a_fresh_peer_never_reach_the_tracker() -> None:
    """The scan sees a peer 3 m ahead and a wall to the left: with the peer's message fresh only the wall is
    tracked (no ghost of the peer to linger behind it); once the peer is stale it is tracked like any return."""
    from companion.perception.tracker import Tracker, TrackerConfig
    from companion.service.fusion import VehicleView

    now = [0.0]
    table = PeerTable("me", ReciprocalConfig(peer_timeout_s=0.5), 0.3)
    table.hear("peer", _peer((3.0, 0.0, 1.0)), 0.0)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def tracked(view_now: float) -> list[list[float]]:
        now[0] = view_now
        v = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: now[0], peers_at=table.mask_at)
        state = M.MAVLink_local_position_ned_message(20, 0.0, 0.0, -1.0, 0, 0, 0)
        state.pack(enc)                   # (packing sets the message's source: the autopilot's)
        v.handle(state)
        dist = [4001] * 72
        dist[0] = 280                     # dead ahead (yaw 0: east, +x): the peer's near side, 2.8 m off
        for k in range(17, 20):           # about 90 deg clockwise: a wall to the right (south)
            dist[k] = 200
        msg = M.MAVLink_obstacle_distance_message(20_000, 0, dist, 5, 10, 4000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)
        msg.pack(enc)
        v.handle(msg)
        v.fuse(now[0])
        return v.tracker.obstacles(now[0], 1.0).pos_m.tolist()

    fresh, stale = tracked(0.1), tracked(2.0)
    assert len(stale) == len(fresh) + 1
    assert all(np.hypot(p[0] - 3.0, p[1]) > 0.6 for p in fresh)


def test_a_fleet_flies_the_fleets_cruise_speed_unless_one_is_set(tmp_path: Path) -> None:
    from companion.service.pilot import Pilot
    from companion.vehicle.airframe import load_airframe

    base = {"log.path": str(tmp_path / "f.jsonl"), "telemetry.enabled": True}
    alone = Pilot(load_service_config(None, **base))
    fleet = Pilot(load_service_config(None, **base, **{"fleet.enabled": True}))
    chosen = Pilot(load_service_config(None, cruise_speed_mps=1.0, **base, **{"fleet.enabled": True}))
    assert alone.cruise is not None and fleet.cruise is not None and chosen.cruise is not None
    assert alone.cruise.speed == load_airframe("ardrone2-indoor").cruise_speed_mps
    assert fleet.cruise.speed == 1.2 and chosen.cruise.speed == 1.0
    assert alone.peers is None and fleet.peers is not None
