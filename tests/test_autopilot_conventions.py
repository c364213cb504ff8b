"""The service's input side against PX4's and ArduCopter's conventions, played with real pymavlink frames:
max-range readings, "healthy, nothing seen", sensor sources, stream requests, thrust and yaw per dialect."""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ConfigError, load_service_config
from companion.core.state import Setpoint
from companion.mavlink.dialect import ARDUPILOT, PX4, YAW_IGNORE
from companion.mavlink.fake import FakeLink
from companion.mavlink.streams import StreamRequests
from companion.service import Reason
from tests.autopilot_helpers import ARDU, GUIDED, PROXIMITY, PX4_OFFBOARD, Autopilot, config

EMPTY_SECTORS = [(o, 2000) for o in range(8)]      # ArduPilot: a sector without a return reads max_distance


def _ardupilot(tmp_path: Path, **kw: Any) -> Autopilot:
    ap = Autopilot(config(tmp_path, **kw), ARDU)
    ap.heartbeat(GUIDED)
    ap.feed(M.MAVLink_attitude_quaternion_message(0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0))     # facing north
    ap.step()
    return ap


def _tracked(ap: Autopilot) -> Any:
    """The obstacles as the next tick sees them (what arrived folded in)."""
    ap.view.fuse(ap.svc.now())
    return ap.view.tracker.obstacles(ap.svc.now(), float(ap.view.pos_m[2]))


def test_ardupilot_sectors_at_max_distance_are_nothing_seen_and_a_return_is_an_obstacle(tmp_path: Path) -> None:
    ap = _ardupilot(tmp_path)
    for _ in range(20):                               # 0.4 s of eight empty sectors
        ap.ms += 20
        for o, cm in EMPTY_SECTORS:
            ap.sector(o, cm)
        ap.state()
    assert len(_tracked(ap)) == 0 and ap.svc.reason is Reason.OK        # no phantom at 20 m, range fresh
    assert ap.view.range_t == ap.svc.now() and sum(ap.view.dropped.values()) == 0
    ap.ms += 20
    ap.sector(M.MAV_SENSOR_ROTATION_YAW_90, 500)      # sector 2 of a vehicle facing north looks east: 5 m
    obs = _tracked(ap)
    assert len(obs) >= 1                              # the arc the 45-degree sector covers at 5 m, in pieces
    rel = obs.pos_m[:, :2] - ap.view.pos_m[:2]
    bearing = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
    assert np.all(np.abs(bearing) <= 22.5 + 5.0)      # within the sector (east, CCW from east in ENU)
    assert np.all(np.linalg.norm(rel, axis=1) <= 5.0 + obs.radius_m + 0.05)
    surface = np.linalg.norm(rel, axis=1) - obs.radius_m       # each piece's near side, seen from the vehicle
    assert float(surface.max()) == pytest.approx(5.0, abs=0.3)


def test_scan_bins_and_3d_points_at_or_beyond_max_range_are_nothing_seen(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    ap.step()
    t0 = ap.view.range_t
    ap.ms += 20
    ap.scan([2000] * 72, max_cm=2000)                 # every bin at max_distance: clear, not a ring of walls
    assert len(_tracked(ap)) == 0 and ap.view.range_t > t0
    ap.ms += 20
    ap.feed(M.MAVLink_obstacle_distance_3d_message(ap.ms, 0, M.MAV_FRAME_BODY_FRD, 1, 12.0, 0.0, 0.0, 0.1, 12.0))
    assert len(_tracked(ap)) == 0 and ap.view.range_t == ap.svc.now()
    assert ap.view.dropped["OBSTACLE_DISTANCE_3D"] == 0
    ap.feed(M.MAVLink_obstacle_distance_3d_message(ap.ms, 0, M.MAV_FRAME_BODY_FRD, 2, 3.0, 0.0, 0.0, 0.1, 12.0))
    assert len(_tracked(ap)) == 1


@settings(max_examples=60, deadline=None)
@given(max_cm=st.integers(100, 60000), over=st.integers(0, 5000), orientation=st.integers(0, 7),
       inside=st.floats(0.05, 0.95))
def test_any_reading_at_or_beyond_max_is_no_obstacle_and_any_inside_is_one(tmp_path_factory: Any, max_cm: int,
                                                                          over: int, orientation: int,
                                                                          inside: float) -> None:
    ap = _ardupilot(tmp_path_factory.mktemp("p"))
    beyond = min(max_cm + over, 65534)
    ap.ms += 20
    ap.sector(orientation, beyond, max_cm)
    assert len(_tracked(ap)) == 0 and ap.view.range_t == ap.svc.now()
    cm = max(21, int(max_cm * inside))
    ap.sector(orientation, cm, max_cm)
    obs = _tracked(ap)
    assert len(obs) >= 1                              # the sector's arc at that range (in pieces where long)
    seen = np.linalg.norm(obs.pos_m[:, :2] - ap.view.pos_m[:2], axis=1)
    # every piece's circle reaches the reading's range and none is further than it plus its own radius
    assert np.all(seen - obs.radius_m <= cm / 100.0 + 0.05 + 0.1 * cm / 100.0)
    assert np.all(seen <= cm / 100.0 + obs.radius_m + 0.05 + 0.1 * cm / 100.0)


def test_ardupilot_open_field_healthy_proximity_without_distance_sensor_is_clear(tmp_path: Path) -> None:
    ap = _ardupilot(tmp_path)
    for i in range(100):                              # 2 s: state at 50 Hz, SYS_STATUS at 5 Hz, no DISTANCE_SENSOR
        if i % 10 == 0:
            ap.sys_status(PROXIMITY, PROXIMITY, PROXIMITY)
        ap.step()
        assert ap.svc.reason is Reason.OK, i
    assert ap.view.received["DISTANCE_SENSOR"] == 0 and ap.view.proximity_t > 0
    for bits in ((PROXIMITY, PROXIMITY, 0), (0, 0, 0)):      # unhealthy, then no sensor at all: hold
        for i in range(40):
            if i % 10 == 0:
                ap.sys_status(*bits)
            ap.step()
        assert ap.svc.reason is Reason.RANGE_STALE, bits
        ap.sys_status(PROXIMITY, PROXIMITY, PROXIMITY)
        ap.step()
        assert ap.svc.reason is Reason.OK


def test_px4_sys_status_proximity_does_not_stand_in_for_range_data(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path, **{"failsafe.require_range_source": True}))
    ap.heartbeat(PX4_OFFBOARD)
    for i in range(40):
        if i % 10 == 0:
            ap.sys_status(PROXIMITY, PROXIMITY, PROXIMITY)
        ap.step()
    assert ap.svc.reason is Reason.NO_RANGE_SOURCE


def test_range_messages_from_configured_sensor_sources_only(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    ap.step()
    v = ap.view
    assert v.sensor_sources == {(1, 158), (1, 196)}
    wall = [65535] * 72
    wall[0] = 300                                     # 3 m ahead
    ms_before = v.sim_ms
    ap.scan(wall, src=(1, 158))                       # a lidar driver on the companion (its own clock)
    assert len(_tracked(ap)) == 1 and v.range_t == ap.svc.now() and v.sim_ms == ms_before
    ap.feed(M.MAVLink_obstacle_distance_3d_message(10**9, 0, M.MAV_FRAME_BODY_FRD, 4, 0.0, 2.0, 0.0, 0.1, 20.0),
            src=(1, 196))
    assert len(_tracked(ap)) == 2
    ignored = v.ignored_source
    ap.scan(wall, src=(1, 197))                       # not configured
    ap.feed(M.MAVLink_distance_sensor_message(0, 20, 2000, 100, 0, 1, 0, 0), src=(2, 158))
    ap.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 3 << 16, 4, 3),
            src=(1, 158))                             # a sensor source cannot pose as the autopilot
    ap.feed(M.MAVLink_local_position_ned_message(ap.ms, 9.0, 9.0, -1.0, 0, 0, 0), src=(1, 196))
    assert v.ignored_source - ignored == 4 and v.custom_mode == PX4_OFFBOARD and v.pos_m[0] == 0.0
    assert {(1, 197), (2, 158)} <= v.foreign_sources


def test_sensor_sources_config(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[mavlink]\nsystem_id = 7\n")
    assert load_service_config(p).mavlink.range_sources() == {(7, 158), (7, 196)}
    p.write_text("[mavlink]\nsensor_sources = [[2, 50], [1, 158]]\n")
    assert load_service_config(p).mavlink.range_sources() == {(2, 50), (1, 158)}
    for bad in ("[[1]]", "[[1, 0]]", "[[1, 'a']]", "'x'", "[[1, 300]]"):
        p.write_text(f"[mavlink]\nsensor_sources = {bad}\n")
        with pytest.raises(ConfigError, match=r"mavlink\.sensor_sources"):
            load_service_config(p)


# ArduCopter's defaults for what guidance brakes with: WPNAV_ACCEL cm/s^2, ANGLE_MAX cdeg, gains, WPNAV_RADIUS cm
ARDU_LIMITS = {"WPNAV_ACCEL": 250.0, "ANGLE_MAX": 3000.0, "PSC_VELXY_P": 2.0, "PSC_POSXY_P": 1.0, "PSC_JERK_XY": 5.0,
               "WPNAV_SPEED": 1000.0}


class AnsweringLink(FakeLink):
    """A FakeLink whose autopilot answers SET_MESSAGE_INTERVAL (refusing `refuse`) and PARAM_REQUEST_READ."""

    def __init__(self, refuse: set[int], params: dict[str, float]) -> None:
        super().__init__()
        self.refuse, self.params = refuse, params

    def send(self, msg: Any) -> None:
        super().send(msg)
        loop = asyncio.get_running_loop()
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = M.MAV_RESULT_DENIED if int(msg.param1) in self.refuse else M.MAV_RESULT_ACCEPTED
            loop.call_soon(self.feed, M.MAVLink_command_ack_message(msg.command, result))
        elif msg.get_type() == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                loop.call_soon(self.feed, M.MAVLink_param_value_message(name.encode(), self.params[name],
                                                                        M.MAV_PARAM_TYPE_INT32, 900, 1))


def _rounds(tmp_path: Path, autopilot: int, mode: int, refuse: set[int], n: int) -> tuple[AnsweringLink, Any]:
    link = AnsweringLink(refuse, {"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 300.0, "WPNAV_SPEED_DN": 100.0, **ARDU_LIMITS})
    cfg = config(tmp_path)

    async def go() -> Any:
        from companion.service import Service

        svc = await Service.create(cfg, link)
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
        link.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, autopilot, base, mode, 4, 3))
        link.feed(M.MAVLink_local_position_ned_message(0, 0.0, 0.0, -1.0, 0, 0, 0))     # state and range
        link.feed(M.MAVLink_obstacle_distance_message(0, 0, [4001] * 72, 5, 10, 4000, 5.0, 0.0,
                                                      M.MAV_FRAME_BODY_FRD))            # data fresh
        req = StreamRequests(svc.view, link, cfg.mavlink, svc.now)
        stop = asyncio.Event()
        for _ in range(n):
            await req.round(stop)
            await asyncio.sleep(0)       # the autopilot's answers arrive between rounds (ROUND_S apart in service)
        return svc.view

    return link, asyncio.run(go())


def _asked(link: FakeLink) -> list[int]:
    return [int(m.param1) for m in link.sent_of("COMMAND_LONG") if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]


def test_streams_are_asked_per_dialect_and_a_refusal_is_never_repeated(tmp_path: Path) -> None:
    link, view = _rounds(tmp_path, ARDU, GUIDED, {M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}, 4)
    asked = _asked(link)
    assert M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE not in asked                       # ArduPilot cannot stream 330
    assert asked.count(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == 1                # refused once, never again
    assert asked.count(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) == 1 and M.MAVLINK_MSG_ID_SYS_STATUS in asked   # data
    # fresh: accepted once, so the three eager rounds do not ask again (nor later, while data flows; an ask
    # during a flight would restart a stream that was cut on purpose)
    assert view.params == {"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 300.0, "WPNAV_SPEED_DN": 100.0, **ARDU_LIMITS}
    assert len(link.sent_of("PARAM_REQUEST_READ")) == 3 + len(ARDU_LIMITS)       # once each: all answered
    link, view = _rounds(tmp_path, M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD, set(), 1)
    asked = {m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
             for m in link.sent_of("PARAM_REQUEST_READ")}
    assert M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE in _asked(link)
    assert asked == {"MPC_ACC_HOR", "MPC_TILTMAX_AIR", "MPC_XY_VEL_P_ACC", "MPC_XY_P", "MPC_XY_VEL_MAX"}


def test_foreign_sources_are_info_once_then_debug_and_real_drops_stay_warnings(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    ap.step()
    req = StreamRequests(ap.view, ap.link, ap.svc.cfg.mavlink, ap.svc.now)
    caplog.set_level(logging.DEBUG, logger="companion")
    for _round in range(3):                           # a ground station and a camera share the link
        for _ in range(100):
            ap.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), src=(255, 190))
            ap.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), src=(1, 100))
        req.report()
    foreign = [r for r in caplog.records if "other sources" in r.getMessage()]
    assert [r.levelno for r in foreign] == [logging.INFO, logging.DEBUG, logging.DEBUG]
    assert "(1, 100)" in foreign[0].getMessage() and "200 so far" in foreign[0].getMessage()
    reports = [r for r in caplog.records if r.pathname.endswith("streams.py")]
    assert not [r for r in reports if r.levelno >= logging.WARNING]
    ap.feed(M.MAVLink_local_position_ned_message(ap.ms, math.nan, 0.0, -1.0, 0, 0, 0))
    req.report()
    warned = [r for r in caplog.records if r.pathname.endswith("streams.py") and r.levelno == logging.WARNING]
    assert len(warned) == 1 and "LOCAL_POSITION_NED" in warned[0].getMessage()


class _Collective:
    """The collective-thrust path's planner side (the GNN's vertical-speed loop), recorded."""

    def __init__(self) -> None:
        self.calls: list[float] = []

    def thrust_fraction(self, climb_mps: float, vz_mps: float, roll: float, pitch: float) -> float:
        self.calls.append(climb_mps)
        return 0.61


def _rates(climb_mps: float) -> Setpoint:
    z = np.zeros(3)
    return Setpoint(z, z, np.array([1.0, 0, 0]), rates_rad_s=np.array([0.1, -0.2, 0.0]), climb_mps=climb_mps)


def _ardupilot_decode(thrust: float, up_mps: float, down_mps: float) -> float:
    """ArduCopter's reading of SET_ATTITUDE_TARGET thrust as a climb rate (GCS_Mavlink.cpp, GUIDED)."""
    thrust = min(1.0, max(0.0, thrust))
    if thrust == 0.5:
        return 0.0
    return (thrust - 0.5) * 2.0 * (up_mps if thrust > 0.5 else down_mps)


@settings(max_examples=80, deadline=None)
@given(climb=st.floats(-5.0, 5.0), up_cm=st.integers(50, 1000), dn_cm=st.integers(30, 500))
def test_ardupilot_thrust_is_the_climb_rate_it_decodes_back(climb: float, up_cm: int, dn_cm: int) -> None:
    params = {"WPNAV_SPEED_UP": float(up_cm), "WPNAV_SPEED_DN": float(dn_cm)}
    ct = ARDUPILOT.climb_thrust
    assert ct is not None and ct.applies(params) and ct.applies({"GUID_OPTIONS": 64.0})
    thrust = ct.thrust(climb, params)
    assert 0.0 <= thrust <= 1.0
    assert _ardupilot_decode(thrust, up_cm / 100, dn_cm / 100) == pytest.approx(
        min(up_cm / 100, max(-dn_cm / 100, climb)), abs=1e-9)


def test_send_rates_encodes_thrust_per_dialect(tmp_path: Path) -> None:
    ap = _ardupilot(tmp_path)
    ap.svc.planner = _Collective()                    # type: ignore[assignment]
    sent = []
    for climb in (0.0, 1.25, -0.75):                  # ArduCopter's defaults: 2.5 m/s up, 1.5 m/s down
        ap.svc.send_rates(_rates(climb))
        sent.append(ap.sent("SET_ATTITUDE_TARGET")[-1])
    assert [m.thrust for m in sent] == pytest.approx([0.5, 0.75, 0.25])
    assert sent[0].type_mask == 128 and sent[0].body_pitch_rate == pytest.approx(0.2)    # FLU -> FRD
    ap.feed(M.MAVLink_param_value_message(b"WPNAV_SPEED_UP", 500.0, M.MAV_PARAM_TYPE_REAL32, 900, 2))
    ap.svc.send_rates(_rates(1.25))
    assert ap.sent("SET_ATTITUDE_TARGET")[-1].thrust == pytest.approx(0.625)
    ap.feed(M.MAVLink_param_value_message(b"GUID_OPTIONS", 8.0, M.MAV_PARAM_TYPE_INT32, 900, 1))
    ap.svc.send_rates(_rates(1.25))                   # bit 3: thrust is thrust, from the vertical-speed loop
    assert ap.sent("SET_ATTITUDE_TARGET")[-1].thrust == pytest.approx(0.61) and ap.svc.planner.calls == [1.25]
    px4 = Autopilot(config(tmp_path))
    px4.heartbeat(PX4_OFFBOARD)
    px4.svc.planner = _Collective()                   # type: ignore[assignment]
    px4.svc.send_rates(_rates(-0.3))
    assert px4.sent("SET_ATTITUDE_TARGET")[-1].thrust == pytest.approx(0.61) and px4.svc.planner.calls == [-0.3]


@pytest.mark.parametrize("autopilot,mode", [(ARDU, GUIDED), (M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)])
@pytest.mark.parametrize("setpoint_mode", ["position", "velocity", "position+velocity"])
def test_both_dialects_hold_the_engaged_heading_through_the_yaw_field(
        tmp_path: Path, autopilot: int, mode: int, setpoint_mode: str) -> None:
    ap = Autopilot(config(tmp_path, **{"planner.setpoint_mode": setpoint_mode}), autopilot)
    ap.heartbeat(mode)
    q = [math.cos(0.4), 0.0, 0.0, math.sin(0.4)]     # NED yaw 0.8 rad
    ap.feed(M.MAVLink_attitude_quaternion_message(0, *q, 0, 0, 0))
    for _ in range(3):
        ap.ms += 20
        ap.scan([4001] * 72)
        ap.state()
    sp = ap.sent("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert ap.svc.reason is Reason.OK and sp.yaw == pytest.approx(0.8)
    assert not sp.type_mask & YAW_IGNORE and sp.type_mask & 2048 and not sp.type_mask & 512
    dialect = ARDUPILOT if autopilot == ARDU else PX4
    assert sp.type_mask == dialect.setpoint_mask(setpoint_mode)


def test_the_request_loop_waits_for_the_autopilot_and_stops_at_once(tmp_path: Path) -> None:
    from companion.service import Service, tasks

    link = AnsweringLink(set(), {})
    cfg = config(tmp_path, lockstep=False)            # on a real vehicle: the loop on the wall clock

    async def go() -> None:
        svc = await Service.create(cfg, link)
        stop = asyncio.Event()
        task = asyncio.create_task(tasks.request_streams(svc, stop))
        await asyncio.sleep(0)                        # the loop runs up to its first wait
        assert not link.sent                          # nothing asked of an autopilot not heard yet
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        link.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, ARDU, base, GUIDED, 4, 3))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0
        while len(_asked(link)) < len(ARDUPILOT.streams) and loop.time() < deadline:
            await asyncio.sleep(0.01)
        assert sorted(_asked(link)) == sorted(mid for mid, _ in ARDUPILOT.streams)
        stop.set()                                    # in the middle of the 5 s between rounds
        await asyncio.wait_for(task, 1.0)

    asyncio.run(go())


@settings(max_examples=60, deadline=None)
@given(xyz=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=3, max_size=3),
       value=st.floats(allow_nan=True, allow_infinity=True, width=32), climb=st.floats(-100.0, 100.0))
def test_bad_home_and_parameter_values_are_dropped_and_thrust_stays_in_range(
        tmp_path_factory: Any, xyz: list[float], value: float, climb: float) -> None:
    ap = _ardupilot(tmp_path_factory.mktemp("h"))
    ap.feed(M.MAVLink_home_position_message(0, 0, 0, *xyz, [1, 0, 0, 0], 0, 0, 0))
    home = ap.view.home_m
    assert (home is None and ap.view.dropped["HOME_POSITION"] == 1) or bool(np.all(np.isfinite(home)))
    for name in (b"WPNAV_SPEED_UP", b"WPNAV_SPEED_DN", b"GUID_OPTIONS"):
        ap.feed(M.MAVLink_param_value_message(name, value, M.MAV_PARAM_TYPE_REAL32, 900, 0))
    assert all(math.isfinite(p) for p in ap.view.params.values())
    ap.svc.planner = _Collective()                    # type: ignore[assignment]
    ap.svc.send_rates(_rates(climb))
    assert 0.0 <= ap.sent("SET_ATTITUDE_TARGET")[-1].thrust <= 1.0


def test_acks_for_any_number_of_commands_are_bounded_and_the_latest_is_kept(tmp_path: Path) -> None:
    ap = _ardupilot(tmp_path)
    for cmd in range(1000, 1300):
        ap.feed(M.MAVLink_command_ack_message(cmd, M.MAV_RESULT_DENIED))
    ap.feed(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED))
    v = ap.view
    assert len(v.acks) <= 64 and len(v.ack_count) <= 64
    assert v.acks[M.MAV_CMD_SET_MESSAGE_INTERVAL] == M.MAV_RESULT_ACCEPTED
    assert v.ack_count[M.MAV_CMD_SET_MESSAGE_INTERVAL] == 1 and 1299 in v.acks and 1000 not in v.acks


def test_in_lockstep_the_ticks_ask_for_the_streams_one_at_a_time_on_the_vehicles_clock(tmp_path: Path) -> None:
    """SITL: the requests go out from the ticks, so at simulated times the flight alone decides; the loop task
    asks nothing. Each waits for its ACK (or ACK_WAIT_S of simulated time) before the next."""
    from companion.mavlink.streams import ACK_WAIT_S
    from companion.service import Service, tasks

    link = FakeLink()
    cfg = config(tmp_path)
    unanswered = M.MAVLINK_MSG_ID_HOME_POSITION

    async def go() -> list[tuple[int, int]]:
        svc = await Service.create(cfg, link)
        stop = asyncio.Event()
        task = asyncio.create_task(tasks.request_streams(svc, stop))
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
        link.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, PX4_OFFBOARD, 4, 3))
        for _ in range(20):                           # let the task run: it only waits on stop
            await asyncio.sleep(0)
        assert not _asked(link) and not task.done()   # nothing without a tick
        asked_at: list[tuple[int, int]] = []
        for ms in range(0, 3000, 20):                 # 3 s of states, answered as the bridge does
            link.feed(M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0, 0, 0))
            for m in link.sent_of("COMMAND_LONG")[len(asked_at):]:
                if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    asked_at.append((int(m.param1), ms))
                    if int(m.param1) != unanswered:   # the autopilot never answers one of them
                        link.feed(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED))
        stop.set()
        await asyncio.wait_for(task, 1.0)
        return asked_at

    asked_at = asyncio.run(go())
    times = [ms for _, ms in asked_at]
    assert len(set(times)) == len(times)              # one request per tick at most
    assert sorted(mid for mid, _ in asked_at) == sorted(mid for mid, _ in PX4.streams)   # each once in 3 s
    gaps = [(mid, b - a) for (mid, a), (_, b) in itertools.pairwise(asked_at)]
    assert all(gap == 20 for mid, gap in gaps if mid != unanswered)     # the next with the tick after the ACK
    assert next(gap for mid, gap in gaps if mid == unanswered) >= ACK_WAIT_S * 1000   # or after the wait
