"""The service against mocked MAVLink streams: pymavlink-encoded messages through a fake link, no sockets."""

from __future__ import annotations

import asyncio
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import ConfigError, ServiceConfig, load_service_config
from companion.core import frames
from companion.mavlink.address import parse_url
from companion.mavlink.dialect import ARDUPILOT, PX4
from companion.mavlink.fake import FakeLink
from companion.service import Phase, Reason, Service
from companion.service.flightlog import replay
from companion.vehicle.airframe import load_airframe

ENC = M.MAVLink(None, srcSystem=1, srcComponent=1)
PX4_OFFBOARD = 6 << 16


def _cfg(tmp_path: Path, **kw) -> ServiceConfig:  # type: ignore[no-untyped-def]
    text = f'goal_m = [0.0, 5.0, 1.0]\nlockstep = true\n[log]\npath = "{tmp_path}/flight.jsonl"\n'
    for k, v in kw.items():
        text += f"{k} = {v}\n"
    p = tmp_path / "svc.toml"
    p.write_text(text)
    return load_service_config(p)


class Rig:
    """A service on a FakeLink, driven by a simulated clock (lockstep: time_boot_ms)."""

    def __init__(self, cfg: ServiceConfig) -> None:
        self.link = FakeLink()
        self.svc = asyncio.run(Service.create(cfg, self.link))
        self.ms = 0

    def feed(self, msg, src=(1, 1)) -> None:  # type: ignore[no-untyped-def]
        self.link.feed(msg, *src)

    def heartbeat(self, custom_mode: int = PX4_OFFBOARD, autopilot: int = M.MAV_AUTOPILOT_PX4,
                  armed: bool = True) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, 4, 3))

    def state(self, pos_ned=(0.0, 0.0, -1.0), vel_ned=(0.0, 0.0, 0.0)) -> None:
        self.feed(M.MAVLink_local_position_ned_message(self.ms, *pos_ned, *vel_ned))

    def scan(self, distances_cm: list[int]) -> None:
        self.feed(M.MAVLink_obstacle_distance_message(self.ms * 1000, 0, distances_cm, 5, 10, 4000, 5.0, 0.0,
                                                      M.MAV_FRAME_BODY_FRD))

    def step(self, dt_s: float = 0.02, scan: list[int] | None = None, state: bool = True) -> None:
        """Scan first, then state: each state message ticks the service (as from a real stream)."""
        self.ms += int(dt_s * 1000)
        if scan is not None:
            self.scan(scan)
        if state:
            self.state()
        else:
            self.svc.tick()

    def setpoints(self) -> list:  # type: ignore[type-arg]
        return self.link.sent_of("SET_POSITION_TARGET_LOCAL_NED")


EMPTY = [4001] * 72


def test_url_forms_and_config_errors(tmp_path: Path) -> None:
    assert parse_url("udpin:127.0.0.1:14540") == ("udpin:127.0.0.1:14540", None)
    assert parse_url("/dev/ttyAMA0:921600") == ("/dev/ttyAMA0", 921600)
    for bad in ("udp://x", "/dev/ttyS0", "tcp:host"):
        with pytest.raises(ValueError, match=r"mavlink\.url"):
            parse_url(bad)
    for text, field in (("rate_hz = 500", "rate_hz"), ("[planner]\nname = 'rrt'", "planner.name"),
                        ("[failsafe]\nstate_timeout_s = -1", "state_timeout_s"), ("speed = 2", "speed"),
                        ("[mavlink]\nurl = 'bogus'", "mavlink.url"), ("goal_m = [1, 2]", "goal_m"),
                        ("rate_hz = 'fast'", "rate_hz"), ("lockstep = 'no'", "lockstep"), ("vehicle = 5", "vehicle"),
                        ("goal_m = [true, 0, 1]", "goal_m"), ("[planner]\nparams = ['k']", "planner.params"),
                        ("[mavlink]\nheartbeat_hz = inf", "mavlink.heartbeat_hz"),
                        ("[mavlink]\nautopilot_component = 0", "mavlink.autopilot_component"),
                        ("[mavlink]\nurl = 'udpin:127.0.0.1:99999'", "1-65535"),
                        ("[failsafe]\nrange_timeout_s = inf", "failsafe.range_timeout_s"),
                        ("[log]\nbackups = -1", "log.backups"),
                        ("[perception]\nground_clear_m = nan", "ground_clear_m"),
                        ("goal_tolerance_m = inf", "goal_tolerance_m")):
        p = tmp_path / "c.toml"
        p.write_text(text)
        with pytest.raises(ConfigError, match=re.escape(field)):
            load_service_config(p)
    cfg = load_service_config(Path("deploy/companion.toml"), **{"planner.name": "apf-cc-3d"})
    assert cfg.planner.name == "apf-cc-3d" and cfg.mavlink.component_id == 196


def test_consumed_messages_become_enu_state_and_obstacles(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.state(pos_ned=(2.0, 1.0, -1.5), vel_ned=(0.5, 0.0, -0.1))
    v = rig.svc.view
    np.testing.assert_allclose(v.pos_m, [1.0, 2.0, 1.5])
    np.testing.assert_allclose(v.vel_mps, [0.0, 0.5, 0.1])
    rig.feed(M.MAVLink_attitude_quaternion_message(0, math.cos(0.25), 0, 0, math.sin(0.25), 0, 0, 0))  # yaw 0.5 NED
    assert v.yaw_rad == pytest.approx(math.pi / 2 - 0.5)
    rig.feed(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR))
    assert v.landed_state == M.MAV_LANDED_STATE_IN_AIR
    # OBSTACLE_DISTANCE, body FRD: bin 0 points along the heading; 0 and UINT16_MAX are no reading
    rig.feed(M.MAVLink_attitude_quaternion_message(0, 1, 0, 0, 0, 0, 0, 0))                           # facing north
    d = [65535] * 72
    d[0], d[18], d[30] = 200, 150, 0
    rig.scan(d)
    v.fuse(rig.svc.now())                                       # as the tick does: what arrived, into the tracker
    obs = v.tracker.obstacles(rig.svc.now(), 1.5)
    assert len(obs) == 2
    near = obs.pos_m[np.argmin(np.linalg.norm(obs.pos_m[:, :2] - [1.0, 4.0], axis=1))]
    assert np.linalg.norm(near[:2] - [1.0, 4.0]) < 0.1          # 2 m north of (1, 2)
    assert np.min(np.linalg.norm(obs.pos_m[:, :2] - [2.5, 2.0], axis=1)) < 0.1   # 1.5 m east
    # DISTANCE_SENSOR down is height, not an obstacle; STATUSTEXT is kept; COMMAND_ACK recorded
    rig.feed(M.MAVLink_distance_sensor_message(0, 5, 800, 148, 0, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 0))
    assert v.height_agl_m == pytest.approx(1.48)
    rig.feed(M.MAVLink_statustext_message(4, b"hello"))
    assert v.texts[-1] == "hello"
    rig.feed(M.MAVLink_command_ack_message(400, 0))
    assert v.acks[400] == 0
    rig.feed(M.MAVLink_obstacle_distance_3d_message(0, 0, M.MAV_FRAME_BODY_FRD, 1, 3.0, 0.0, -0.5, 0.1, 20))
    v.fuse(rig.svc.now())
    assert len(v.tracker.obstacles(rig.svc.now(), 1.5)) == 3


def test_bad_values_are_dropped_and_counted_and_foreign_sources_ignored(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.state(pos_ned=(1.0, 1.0, -1.0))
    rig.feed(M.MAVLink_local_position_ned_message(0, math.nan, 0, -1, 0, 0, 0))
    rig.feed(M.MAVLink_attitude_quaternion_message(0, 5.0, 0, 0, 0, 0, 0, 0))
    rig.feed(M.MAVLink_local_position_ned_message(0, 9.0, 9.0, -1, 0, 0, 0), src=(7, 1))
    v = rig.svc.view
    np.testing.assert_allclose(v.pos_m, [1.0, 1.0, 1.0])
    assert v.dropped["LOCAL_POSITION_NED"] == 1 and v.dropped["ATTITUDE_QUATERNION"] == 1
    assert v.ignored_source == 1
    rig.link.feed(b"\xfd\x09garbage\xfe\x00\x01" * 20)          # noise on the wire: no crash, no state change
    np.testing.assert_allclose(v.pos_m, [1.0, 1.0, 1.0])


@pytest.mark.parametrize("dialect,autopilot,mode", [(PX4, M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD),
                                                    (ARDUPILOT, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 4)])
def test_setpoint_encoding_per_dialect(tmp_path: Path, dialect, autopilot, mode) -> None:  # type: ignore[no-untyped-def]
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat(custom_mode=mode, autopilot=autopilot)
    for _ in range(3):
        rig.step(scan=EMPTY)
    sp = rig.setpoints()[-1]
    assert rig.svc.view.dialect is dialect
    # cruise (the default): position + velocity, the velocity north toward the goal (NED x), the position
    # the path's anchor where the vehicle is (it has not been pushed off its line)
    assert sp.type_mask == dialect.setpoint_mask("position+velocity") and sp.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert sp.time_boot_ms == rig.ms                                   # lockstep: stamped with the state's time
    assert (sp.x, sp.y, sp.z) == pytest.approx((0.0, 0.0, -1.0), abs=0.05)
    assert sp.vx > 0.0 and abs(sp.vy) < 1e-9 and sp.vz == 0.0
    for _ in range(60):                                                # the velocity ramps up to cruise speed
        rig.step(scan=EMPTY)
    assert rig.setpoints()[-1].vx == pytest.approx(load_airframe("ardrone2-indoor").cruise_speed_mps)
    if dialect is ARDUPILOT:
        # GUIDED pos+vel+yaw
        assert sp.type_mask == ARDUPILOT.setpoint_mask("position+velocity") == 2496 and not sp.type_mask & (512 | 1024)


def test_failsafes_and_their_reaction_times(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)               # a scan before the first state cannot be placed: it is dropped
    rig.step(scan=EMPTY)
    assert rig.svc.reason is Reason.OK
    # range data goes quiet: hold after 0.5 s
    t_range = rig.svc.view.range_t
    while rig.svc.reason is Reason.OK:
        rig.step()
    assert rig.svc.reason is Reason.RANGE_STALE
    assert 0.5 < rig.svc.now() - t_range <= 0.5 + 0.021
    held = rig.setpoints()[-1]
    assert (held.x, held.y, held.vx) == pytest.approx((0.0, 0.0, 0.0))
    rig.step(scan=EMPTY)
    assert rig.svc.reason is Reason.OK
    # the state stream stops but time goes on (scans keep coming): hold after 0.3 s
    t_state = rig.svc.view.state_t
    for _ in range(20):
        rig.step(scan=EMPTY, state=False)
        if rig.svc.reason is Reason.STATE_STALE:
            break
    assert rig.svc.reason is Reason.STATE_STALE and 0.3 < rig.svc.now() - t_state <= 0.3 + 0.021
    texts = [m.text for m in rig.link.sent_of("STATUSTEXT")]
    assert any("range_stale" in t for t in texts) and any("state_stale" in t for t in texts)


def test_planner_error_holds(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)
    rig.svc.goal = np.array([math.nan, 1.0, 1.0])
    rig.step(scan=EMPTY)
    assert rig.svc.reason is Reason.PLANNER_ERROR
    assert rig.setpoints()[-1].vx == 0.0


def test_engagement_rules(tmp_path: Path) -> None:
    # without auto_engage the service waits for the pilot's mode and commands nothing before it; on PX4
    # it streams "hold here" meanwhile, because PX4 only accepts OFFBOARD while setpoints stream
    cfg = _cfg(tmp_path)
    rig = Rig(load_service_config(None, lockstep=False, goal_m=(0.0, 5.0, 1.0),
                                  **{"log.path": str(tmp_path / "f.jsonl")}))
    rig.heartbeat(custom_mode=3 << 16)                     # POSCTL
    for _ in range(3):
        rig.step(scan=EMPTY)
    waiting = rig.setpoints()
    assert len(waiting) == 3 and rig.svc.reason is Reason.NOT_ENGAGED
    assert all((m.x, m.y, m.z, m.vx) == (0.0, 0.0, -1.0, 0.0) for m in waiting)    # where it is, at rest
    assert not rig.link.sent_of("COMMAND_LONG") or all(m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                                                       for m in rig.link.sent_of("COMMAND_LONG"))
    ardu = Rig(load_service_config(None, lockstep=False, goal_m=(0.0, 5.0, 1.0),
                                   **{"log.path": str(tmp_path / "a.jsonl")}))
    ardu.heartbeat(custom_mode=5, autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA)     # LOITER
    ardu.step(scan=EMPTY)
    assert ardu.setpoints() == []                          # GUIDED needs no stream: nothing until it
    # the pilot switches to OFFBOARD: the planner takes over, heading kept as it was
    rig.heartbeat(custom_mode=PX4_OFFBOARD)
    for _ in range(10):
        rig.step(scan=EMPTY)
    sp = rig.setpoints()[-1]
    # NED: toward the goal 5 m north (the speed ramps up on the service's own clock)
    assert rig.svc.reason is Reason.OK and sp.vx > 0.0 and abs(sp.vy) < 1e-3 * sp.vx
    # auto_engage: arm, take off, stream, switch to OFFBOARD, then release when the pilot takes another mode
    auto = Rig(load_service_config(None, lockstep=True, goal_m=(0.0, 5.0, 1.0),
                                   **{"engage.auto": True, "log.path": str(cfg.log.path)}))
    auto.heartbeat(custom_mode=3 << 16, armed=False)
    auto.step(scan=EMPTY)                                  # (the scan before the first position is not placed)
    assert auto.svc.phase is Phase.WAIT                    # pre-flight: no range source heard yet
    auto.step(scan=EMPTY)
    auto.step(scan=EMPTY)
    cmds = [m.command for m in auto.link.sent_of("COMMAND_LONG")]
    assert M.MAV_CMD_COMPONENT_ARM_DISARM in cmds and auto.svc.phase is Phase.ARM
    auto.heartbeat(custom_mode=3 << 16, armed=True)
    for _ in range(60):
        auto.step(scan=EMPTY)
    assert M.MAV_CMD_NAV_TAKEOFF in [m.command for m in auto.link.sent_of("COMMAND_LONG")]
    auto.feed(M.MAVLink_command_ack_message(M.MAV_CMD_NAV_TAKEOFF, 0))
    for _ in range(100):
        auto.step(scan=EMPTY)
    assert auto.svc.phase is Phase.SWITCH
    sets = [m for m in auto.link.sent_of("COMMAND_LONG") if m.command == M.MAV_CMD_DO_SET_MODE]
    assert sets and sets[-1].param2 == 6
    assert len(auto.setpoints()) > 50                      # streamed before asking for the mode
    auto.heartbeat(custom_mode=PX4_OFFBOARD)
    auto.step(scan=EMPTY)
    assert auto.svc.phase is Phase.ENGAGED and auto.svc.reason is Reason.OK
    auto.heartbeat(custom_mode=3 << 16)                    # the pilot takes POSCTL
    auto.step(scan=EMPTY)
    assert auto.svc.phase is Phase.RELEASED
    assert any("pilot took control" in m.text for m in auto.link.sent_of("STATUSTEXT"))


def test_arrival_is_reported_once_and_replay_reproduces_setpoints(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)
    rig.ms += 20
    rig.scan(EMPTY)
    rig.state(pos_ned=(5.0, 0.0, -1.0))            # ticks
    rig.step(state=False, scan=EMPTY)
    assert rig.svc.reason is Reason.ARRIVED
    assert [m.text for m in rig.link.sent_of("STATUSTEXT")].count("companion: arrived at goal") == 1
    from companion.service.flightlog import replay

    rig.svc.close()
    n, bad = replay(tmp_path / "flight.jsonl")
    assert n >= 2 and bad == 0


def test_any_planner_exception_holds_and_never_ends_the_service(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)

    def broken(*args: object, **kw: object) -> None:
        raise RuntimeError("a planner bug")

    rig.svc.planner = type("Broken", (), {"plan": staticmethod(broken)})()   # type: ignore[assignment]
    rig.step(scan=EMPTY)                                   # state-driven tick
    assert rig.svc.reason is Reason.PLANNER_ERROR and rig.setpoints()[-1].vx == 0.0
    rig.step(scan=EMPTY, state=False)                      # timer tick: same, no exception escapes
    assert rig.svc.reason is Reason.PLANNER_ERROR
    assert any("planner_error" in m.text for m in rig.link.sent_of("STATUSTEXT"))
    rig.svc.flightlog.close()
    recs = [json.loads(line) for line in (tmp_path / "flight.jsonl").read_text().splitlines()]
    holds = [r for r in recs if r["reason"] == "planner_error"]
    assert holds and holds[-1]["sent"]["mode"] == "position"        # failsafe ticks are in the log too


def test_holds_latch_and_reengaging_starts_from_where_the_vehicle_is(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.svc.goal = None
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.feed(M.MAVLink_local_position_ned_message(rig.ms, 0.5, 0.0, -1.0, 0, 0, 0))   # drifts 0.5 m north
    held = rig.setpoints()[-1]
    assert rig.svc.reason is Reason.NO_GOAL and (held.x, held.y) == (0.0, 0.0)      # holds where it was
    # the pilot takes POSCTL, flies 30 m away, and switches back: the hold is where it is now
    rig.heartbeat(custom_mode=3 << 16)
    rig.step(scan=EMPTY)
    rig.heartbeat()
    rig.ms += 20
    rig.feed(M.MAVLink_local_position_ned_message(rig.ms, 30.0, 20.0, -1.0, 0, 0, 0))
    held = rig.setpoints()[-1]
    assert (held.x, held.y) == (30.0, 20.0)


def test_range_speed_cap_sends_the_capped_velocity(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path, **{"[failsafe]\nrange_speed_cap_mps": "0.1"}))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)
    for _ in range(40):
        rig.step()
    sp = rig.setpoints()[-1]
    assert rig.svc.reason is Reason.RANGE_STALE
    assert sp.type_mask == PX4.setpoint_mask("velocity") and math.hypot(sp.vx, sp.vy) == pytest.approx(0.1)


def test_ticks_follow_rate_hz_not_a_faster_state_stream(tmp_path: Path) -> None:
    rig = Rig(load_service_config(None, lockstep=False, goal_m=(0.0, 5.0, 1.0), rate_hz=20.0,
                                  **{"log.path": str(tmp_path / "f.jsonl")}))
    rig.heartbeat()
    for _ in range(100):                                   # 1 s of state at 100 Hz
        rig.step(dt_s=0.01, scan=EMPTY)
    assert 19 <= len(rig.setpoints()) <= 21


def test_setpoints_hold_the_heading_they_engaged_with(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    yaw_ned = 1.0
    q = frames.euler_to_quat(0.0, 0.0, yaw_ned)
    rig.feed(M.MAVLink_attitude_quaternion_message(0, *q.tolist(), 0, 0, 0))
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)
    assert rig.setpoints()[-1].yaw == pytest.approx(yaw_ned)
    assert not rig.setpoints()[-1].type_mask & 1024                  # PX4 follows the yaw field


def test_replay_skips_a_last_line_cut_by_a_kill(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    for _ in range(4):
        rig.step(scan=EMPTY)
    rig.svc.flightlog.close()
    path = tmp_path / "flight.jsonl"
    text = path.read_text()
    path.write_text(text + text.splitlines()[-1][:40])       # a torn record at the end
    n, bad = replay(path)
    assert n >= 3 and bad == 0
    path.write_text(text.splitlines()[0][:40] + "\n" + text)  # a damaged record elsewhere is an error
    with pytest.raises(ValueError, match="not a flight-log record"):
        replay(path)


def test_range_freshness_needs_real_obstacle_readings(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    rig.step(scan=EMPTY)
    assert rig.svc.reason is Reason.OK
    v = rig.svc.view
    t0 = v.range_t
    altimeter = M.MAVLink_distance_sensor_message(0, 5, 800, 148, 0, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 0)
    overhead = M.MAVLink_distance_sensor_message(0, 5, 800, 90, 0, 1, M.MAV_SENSOR_ROTATION_PITCH_90, 0)
    unknown = M.MAVLink_obstacle_distance_message(0, 0, [65535] * 72, 5, 10, 4000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)
    odd_frame = M.MAVLink_obstacle_distance_message(0, 0, [300] * 72, 5, 10, 4000, 5.0, 0.0,
                                                    M.MAV_FRAME_BODY_OFFSET_NED)
    n_obstacles = len(v.tracker.obstacles(rig.svc.now(), 1.0))
    dropped = v.dropped["OBSTACLE_DISTANCE"]
    for _ in range(40):                      # 0.8 s of altimeter, ceiling sensor and empty/odd scans only
        rig.ms += 20
        for m in (altimeter, overhead, unknown, odd_frame):
            rig.feed(m)
        rig.state()
    assert v.range_t == t0 and rig.svc.reason is Reason.RANGE_STALE
    assert v.dropped["OBSTACLE_DISTANCE"] - dropped == 80 and v.overhead_m == 0.9 and v.height_agl_m == 1.48
    assert len(v.tracker.obstacles(rig.svc.now(), 1.0)) == n_obstacles     # the ceiling is not an obstacle ahead


def test_every_sensor_rotation_is_understood_and_garbage_dropped(tmp_path: Path) -> None:
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat()
    rig.step(scan=EMPTY)
    v = rig.svc.view
    # ROLL_180 (8) still looks forward: an obstacle 3 m ahead of a vehicle heading east (ENU yaw 0)
    rig.feed(M.MAVLink_distance_sensor_message(0, 5, 800, 300, 0, 2, M.MAV_SENSOR_ROTATION_ROLL_180, 0))
    v.fuse(rig.svc.now())
    obs = v.tracker.obstacles(rig.svc.now(), 1.0)
    assert len(obs) and float(np.min(np.abs(obs.pos_m[:, 0] - 3.0))) < 0.3
    rig.feed(M.MAVLink_distance_sensor_message(0, 5, 800, 300, 0, 3, M.MAV_SENSOR_ROTATION_CUSTOM, 0))
    assert v.dropped["DISTANCE_SENSOR"] == 1                 # CUSTOM says no axis: dropped, counted
    rig.feed(M.MAVLink_local_position_ned_message(rig.ms, 0.0, 0.0, -1.0, 1e30, 0.0, 0.0))
    rig.feed(M.MAVLink_obstacle_distance_3d_message(0, 0, M.MAV_FRAME_BODY_FRD, 1, 1e30, 0.0, 0.0, 0.1, 20))
    assert v.dropped["LOCAL_POSITION_NED"] == 1 and v.dropped["OBSTACLE_DISTANCE_3D"] == 1
    assert float(np.abs(v.vel_mps).max()) < 1.0


def test_auto_engage_on_ardupilot_arms_in_guided_and_takes_off_to_the_altitude(tmp_path: Path) -> None:
    rig = Rig(load_service_config(None, lockstep=True, goal_m=(0.0, 5.0, 1.0),
                                  **{"engage.auto": True, "engage.takeoff_alt_m": 1.5,
                                     "log.path": str(tmp_path / "f.jsonl")}))
    ardu = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    rig.heartbeat(custom_mode=5, autopilot=ardu, armed=False)              # LOITER, disarmed
    for _ in range(60):
        rig.step(scan=EMPTY)
    cmds = rig.link.sent_of("COMMAND_LONG")
    assert [c.param2 for c in cmds if c.command == M.MAV_CMD_DO_SET_MODE][:1] == [4.0]     # GUIDED first
    assert M.MAV_CMD_COMPONENT_ARM_DISARM not in [c.command for c in cmds]
    rig.heartbeat(custom_mode=4, autopilot=ardu, armed=False)              # now in GUIDED
    for _ in range(60):
        rig.step(scan=EMPTY)
    assert M.MAV_CMD_COMPONENT_ARM_DISARM in [c.command for c in rig.link.sent_of("COMMAND_LONG")]
    # while its own sequence runs the service only says "hold here" (lockstep paces the bridge by it)
    assert all((m.x, m.y, m.z) == (0.0, 0.0, -1.0) for m in rig.setpoints())
    rig.heartbeat(custom_mode=4, autopilot=ardu, armed=True)
    for _ in range(60):
        rig.step(scan=EMPTY)
    take = [c for c in rig.link.sent_of("COMMAND_LONG") if c.command == M.MAV_CMD_NAV_TAKEOFF]
    assert take and take[-1].param7 == 1.5 and all(math.isfinite(getattr(take[-1], f"param{i}")) for i in range(1, 8))
    assert not rig.link.sent_of("PARAM_SET")           # MIS_TAKEOFF_ALT is PX4's


def test_lockstep_answers_a_repeated_state_again_and_never_ticks_twice_on_one(tmp_path: Path) -> None:
    rig = Rig(load_service_config(None, lockstep=True, goal_m=(0.0, 5.0, 1.0),
                                  **{"log.path": str(tmp_path / "f.jsonl")}))
    rig.heartbeat(custom_mode=PX4_OFFBOARD)
    for _ in range(60):                                # 1.2 s of the bridge's clock
        rig.step(scan=EMPTY)
    ticks, sent = rig.svc.stats.ticks, len(rig.setpoints())
    rig.state()                                        # the bridge repeats the state it waits on
    assert rig.svc.stats.ticks == ticks                # not planned again: the flight is the same
    again = rig.setpoints()
    assert len(again) == sent + 1 and again[-1].to_dict() == again[-2].to_dict()
    rig.ms -= 20
    rig.state()                                        # an older, stale datagram: nothing
    assert rig.svc.stats.ticks == ticks and len(rig.setpoints()) == sent + 1
    rig.ms += 20
    rig.step(scan=EMPTY)                               # a new state: a tick
    assert rig.svc.stats.ticks == ticks + 1
    rig.ms = 0
    rig.step(scan=EMPTY)                               # the bridge restarted (over a second back): a tick
    assert rig.svc.stats.ticks == ticks + 2


def test_taking_control_back_and_handing_it_over_again_starts_a_new_path(tmp_path: Path) -> None:
    """The pilot takes POSCTL mid-flight and later hands OFFBOARD back: guidance starts a new path from where
    the vehicle is then (no cruise velocity carried over to ramp from, no anchor of the old line to pull
    toward, the response meter's window afresh), as after any hold."""
    rig = Rig(load_service_config(None, lockstep=False, goal_m=(0.0, 20.0, 1.0),
                                  **{"log.path": str(tmp_path / "f.jsonl")}))
    rig.heartbeat()
    for k in range(20):                                   # engaged, cruising north
        rig.ms += 20
        rig.scan([4001] * 72)
        rig.feed(M.MAVLink_local_position_ned_message(rig.ms, 0.02 * k, 0.0, -1.0, 1.0, 0, 0))
    cruise = rig.svc.pilot.guidance.cruise
    assert cruise is not None and cruise.vel is not None and cruise.anchor is not None
    rig.heartbeat(custom_mode=3 << 16)                    # POSCTL: the pilot has it
    rig.ms += 20
    rig.scan([4001] * 72)
    rig.feed(M.MAVLink_local_position_ned_message(rig.ms, 0.5, 3.0, -1.0, 0, 0, 0))
    assert rig.svc.reason is Reason.NOT_ENGAGED
    assert cruise.vel is None and cruise.anchor is None   # the next engagement starts a new path


def test_a_vehicle_with_no_range_source_is_told_so_by_name_engaged_by_the_pilot_or_not(tmp_path: Path) -> None:
    """No auto-engagement, the vehicle in POSCTL, no rangefinder ever heard: once the sensors had their grace
    the service says so by name (STATUSTEXT and the reason), before anyone switches to OFFBOARD."""
    rig = Rig(_cfg(tmp_path))
    rig.heartbeat(custom_mode=3 << 16)
    for _ in range(150):                                  # 3 s of state, no range message at all
        rig.step()
    texts = [m.text for m in rig.link.sent_of("STATUSTEXT")]
    assert rig.svc.reason is Reason.NO_RANGE_SOURCE
    assert any("no range source heard" in t for t in texts)
