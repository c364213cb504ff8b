"""The bridge's MAVLink face in process (no threads): setpoint decoding per axis, yaw rate, stream
intervals per link, and which datagrams may change where a link sends."""

from __future__ import annotations

import math
import socket
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.vehicle.airframe import load_airframe
from hil_bridge.bridge import Bridge
from hil_bridge.config import BridgeConfig
from hil_bridge.mavlink_handlers import _message_interval, _position_target
from hil_bridge.mavlink_link import Link, LinkConfig
from hil_bridge.modes import Mode
from hil_bridge.params import param_specs
from tests.bridge_helpers import free_port

ENC = M.MAVLink(None, srcSystem=255, srcComponent=190)


@pytest.fixture
def bridge():  # type: ignore[no-untyped-def]
    links = (LinkConfig("offboard", free_port(), free_port()),
             LinkConfig("gcs", free_port(), free_port(), profile="gcs"))
    b = Bridge.create(replace(BridgeConfig(ground_truth=None, spawn="start"), links=links).validate())
    b.face._state = b.physics.state()
    yield b
    b.close()


def _target(mask: int, frame: int = M.MAV_FRAME_LOCAL_NED, **kw: float) -> Any:
    v = {"x": 0.0, "y": 0.0, "z": 0.0, "vx": 0.0, "vy": 0.0, "vz": 0.0, "yaw": 0.0, "yaw_rate": 0.0, **kw}
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, v["x"], v["y"], v["z"], v["vx"],
                                                           v["vy"], v["vz"], 0, 0, 0, v["yaw"], v["yaw_rate"])


def test_type_mask_axes_are_decoded_one_by_one(bridge) -> None:  # type: ignore[no-untyped-def]
    # x y velocity with an altitude (NED z = -1.5): position x, y ignored, z kept
    _position_target(bridge.face, bridge.face.links[0], _target(0b110111000011, vx=0.5, z=-1.5))
    sp = bridge.autopilot.setpoint
    assert sp.kind == "posvel"
    assert math.isnan(sp.pos_m[0]) and math.isnan(sp.pos_m[1]) and sp.pos_m[2] == pytest.approx(1.5)
    np.testing.assert_allclose(sp.vel_mps, [0.0, 0.5, 0.0], atol=1e-12)      # NED north -> ENU y


def test_a_yaw_rate_is_flown_when_yaw_is_ignored(bridge) -> None:  # type: ignore[no-untyped-def]
    _position_target(bridge.face, bridge.face.links[0], _target(0b010111000111, M.MAV_FRAME_BODY_NED, yaw_rate=0.8))
    sp = bridge.autopilot.setpoint
    assert sp.kind == "vel" and sp.yaw_rate_rad_s == pytest.approx(-0.8)       # NED clockwise -> ENU
    yaw0 = bridge.physics.state().euler_rad[2]
    ap = bridge.autopilot
    ap.armed, ap.mode = True, Mode.OFFBOARD
    for _ in range(240):                                # 1 s of the autopilot's offboard law (its default profile)
        st = bridge.physics.state()
        ap.offboard_setpoint(replace(sp, t_s=st.t_s))
        bridge.physics.step(ap.update(st, []), st)
    turned = math.remainder(bridge.physics.state().euler_rad[2] - yaw0, math.tau)
    assert -1.0 < turned < -0.4                         # turning clockwise at about 0.8 rad/s after the spin-up


def test_sensor_intervals_are_kept_and_interval_zero_restores_the_links_own_default(bridge) -> None:  # type: ignore[no-untyped-def]
    sent: list[int] = []
    parser = M.MAVLink(None)
    on, gcs = bridge.face.links
    on.send_bytes = lambda buf: sent.extend(m.get_msgId() for m in parser.parse_buffer(buf) or [])  # type: ignore[method-assign]
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1e6, 0, 0, 0, 0, 0)
    assert _message_interval(bridge.face, on, cmd) == M.MAV_RESULT_ACCEPTED
    for _ in range(480):                                # 2 s
        bridge.step()
    assert 1 <= sent.count(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) <= 3            # 1 Hz, not the sensors' 20 Hz
    assert 35 <= sent.count(M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE) <= 41        # untouched: every scan
    version = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 1e5, 0, 0, 0, 0, 0)
    assert _message_interval(bridge.face, on, version) == M.MAV_RESULT_UNSUPPORTED       # REQUEST_MESSAGE it
    fast = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                          M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 2e4, 0, 0, 0, 0, 0)
    reset = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0)
    _message_interval(bridge.face, gcs, fast)
    _message_interval(bridge.face, gcs, reset)
    assert gcs.intervals_s[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(1.0)   # PX4's normal mode: 1 Hz


def test_a_ground_station_link_streams_at_px4_normal_mode_rates(bridge) -> None:  # type: ignore[no-untyped-def]
    sent: list[str] = []
    parser = M.MAVLink(None)
    gcs = bridge.face.links[1]
    gcs.send_bytes = lambda buf: sent.extend(m.get_type() for m in parser.parse_buffer(buf) or [])  # type: ignore[method-assign]
    for _ in range(480):                                # 2 s
        bridge.step()
    assert 29 <= sent.count("ATTITUDE") <= 31 and 9 <= sent.count("GLOBAL_POSITION_INT") <= 11
    assert 1 <= sent.count("LOCAL_POSITION_NED") <= 3 and 1 <= sent.count("OBSTACLE_DISTANCE") <= 3
    assert "ATTITUDE_QUATERNION" not in sent and sent.count("HEARTBEAT") >= 2


def test_a_ground_station_gets_its_stream_every_100_ms_in_whole_frames(bridge) -> None:  # type: ignore[no-untyped-def]
    datagrams: list[bytes] = []
    gcs = bridge.face.links[1]
    gcs.send_bytes = datagrams.append  # type: ignore[method-assign]
    for _ in range(480):                                # 2 s
        bridge.step()
    parser = M.MAVLink(None)
    types = [m.get_type() for d in datagrams for m in parser.parse_buffer(d) or []]
    assert 19 <= len(datagrams) <= 21 and types.count("ATTITUDE") >= 29 and "BAD_DATA" not in types


def test_ground_truth_rows_are_written_out_every_n_rows_and_at_close(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from hil_bridge.groundtruth import GroundTruthLog

    links = (LinkConfig("offboard", free_port(), free_port()),)
    b = Bridge.create(replace(BridgeConfig(ground_truth=None, spawn="start"), links=links).validate())
    path = tmp_path / "gt.csv"
    try:
        log = GroundTruthLog(path, flush_rows=12)
        st = b.physics.state()
        for _ in range(11):
            log.write(st, b.physics.rotor_speeds(), "POSCTL", False, None, "")
        assert len(path.read_text().splitlines()) == 1              # the header only
        log.write(st, b.physics.rotor_speeds(), "POSCTL", False, None, "")
        assert len(path.read_text().splitlines()) == 13
        log.write(st, b.physics.rotor_speeds(), "POSCTL", False, None, "")
        log.close()
        assert len(path.read_text().splitlines()) == 14
    finally:
        b.close()


def test_only_a_valid_frame_moves_a_links_peer() -> None:
    local, remote = free_port(), free_port()
    link = Link(LinkConfig("offboard", local, remote))
    try:
        stray, client = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        stray.sendto(b"", ("127.0.0.1", local))
        stray.sendto(b"\xfd\x05garbage", ("127.0.0.1", local))
        client.bind(("127.0.0.1", 0))
        client.sendto(ENC.heartbeat_encode(6, 8, 0, 0, 4).pack(ENC), ("127.0.0.1", local))
        got: list[Any] = []
        for _ in range(200):
            got += link.receive()
            if got:
                break
            socket.socket().close()
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        assert link.peer == client.getsockname()
        stray.sendto(b"noise", ("127.0.0.1", local))
        for _ in range(50):
            link.receive()
        assert link.peer == client.getsockname()                        # the noise did not take it over
        stray.close()
        client.close()
    finally:
        link.close()


def test_parameter_names_fit_the_16_character_mavlink_field() -> None:
    for name in param_specs(load_airframe()):
        assert len(name) <= 16, name


def test_auto_takeoff_by_mode_climbs_mis_takeoff_alt_above_where_it_is(bridge) -> None:  # type: ignore[no-untyped-def]
    from hil_bridge.modes import Mode

    ap = bridge.autopilot                     # hovering at the scenario start (1 m): PX4 climbs from there
    assert ap.params.set("MIS_TAKEOFF_ALT", 3.0) is None
    assert ap.request_mode(Mode.AUTO_TAKEOFF) is None
    z0 = ap.estimate(bridge.physics.state())[0][2]        # where the autopilot believes it is
    assert ap.mode is Mode.AUTO_TAKEOFF and ap.hold_m[2] == pytest.approx(z0 + 3.0)
    assert ap.messages[-1] == (6, "Using minimum takeoff altitude: 3.00 m")


def test_scan_messages_state_the_configured_ranges() -> None:
    from hil_bridge.sensors import SensorConfig

    links = (LinkConfig("offboard", free_port(), free_port()),)
    cfg = replace(BridgeConfig(ground_truth=None, spawn="start"), links=links,
                  sensors=SensorConfig(scan_range_m=10.0, down_range_m=4.0)).validate()
    b = Bridge.create(cfg)
    try:
        scan = b.sensors.scan(b.physics.state())
        enc = {mid: cls(*fields) for mid, cls, fields in b.face._encode_scan(scan)}
        od = enc[M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE]
        assert od.max_distance == 1000 and max(od.distances) <= 1001            # "nothing within 10 m"
        assert enc[M.MAVLINK_MSG_ID_DISTANCE_SENSOR].max_distance == 400
    finally:
        b.close()


def test_without_the_scanner_no_obstacle_distance_is_sent() -> None:
    from hil_bridge.sensors import SensorConfig

    links = (LinkConfig("offboard", free_port(), free_port()),)
    cfg = replace(BridgeConfig(ground_truth=None, spawn="start"), links=links,
                  sensors=SensorConfig(scan=False)).validate()
    b = Bridge.create(cfg)
    try:
        ids = [mid for mid, _, _ in b.face._encode_scan(b.sensors.scan(b.physics.state()))]
        assert M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE not in ids and M.MAVLINK_MSG_ID_DISTANCE_SENSOR in ids
    finally:
        b.close()


@pytest.mark.parametrize("text,field", [('physics_hz = "240"', "physics_hz"), ('lockstep = "yes"', "lockstep"),
                                        ('seed = "abc"', "seed"), ("scenario = 5", "scenario"),
                                        ("home_alt_m = nan", "home_alt_m"), ("link = []", r"\[\[link\]\]"),
                                        ('ground_truth = "/proc/nope/gt.csv"', "ground_truth"),
                                        ("ground_truth_flush_rows = 0", "ground_truth_flush_rows"),
                                        ("ground_truth_flush_rows = 1.5", "ground_truth_flush_rows")])
def test_bridge_config_errors_name_the_field(tmp_path, text: str, field: str) -> None:  # type: ignore[no-untyped-def]
    from hil_bridge.config import ConfigError, load_config

    p = tmp_path / "b.toml"
    p.write_text(text + "\n")
    with pytest.raises(ConfigError, match=field):
        cfg = load_config(p)
        Bridge.create(replace(cfg, links=(LinkConfig("offboard", free_port(), free_port()),))
                      if cfg.links else cfg).close()


def test_get_message_interval_answers_with_the_interval_in_force(bridge) -> None:  # type: ignore[no-untyped-def]
    got: list[Any] = []
    parser = M.MAVLink(None)
    on = bridge.face.links[0]
    on.send_bytes = lambda buf: got.extend(parser.parse_buffer(buf) or [])  # type: ignore[method-assign]
    for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
        bridge.face.handle(on, M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mid,
                                                              0, 0, 0, 0, 0, 0))
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    answers = [(m.message_id, m.interval_us) for m in got if m.get_type() == "MESSAGE_INTERVAL"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 2
    assert answers == [(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000), (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0)]


def test_ground_truth_rows_carry_a_rate_setpoint(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from hil_bridge.autopilot import OffboardSetpoint
    from hil_bridge.groundtruth import GroundTruthLog, read_ground_truth

    links = (LinkConfig("offboard", free_port(), free_port()),)
    b = Bridge.create(replace(BridgeConfig(ground_truth=None, spawn="start"), links=links).validate())
    try:
        log = GroundTruthLog(tmp_path / "gt.csv")
        st = b.physics.state()
        sp = OffboardSetpoint("rates", 0.0, rates_rad_s=np.array([0.1, -0.2, 0.3]), thrust=0.55)
        log.write(st, b.physics.rotor_speed_rad_s, "OFFBOARD", True, sp, "")
        log.write(st, b.physics.rotor_speed_rad_s, "OFFBOARD", True, None, "")
        log.close()
        gt = read_ground_truth(tmp_path / "gt.csv")
        np.testing.assert_allclose([gt[k][0] for k in ("sp_p_rad_s", "sp_q_rad_s", "sp_r_rad_s", "sp_thrust")],
                                   [0.1, -0.2, 0.3, 0.55])
        assert math.isnan(gt["sp_thrust"][1])
    finally:
        b.close()


def test_body_ned_offsets_turn_with_the_heading(bridge) -> None:  # type: ignore[no-untyped-def]
    """BODY_NED: x forward / y right of the vehicle's heading (here east), offsets from where it is."""
    st = bridge.physics.state()
    _position_target(bridge.face, bridge.face.links[0], _target(0b110111111000, M.MAV_FRAME_BODY_NED, x=1.0, y=0.5))
    sp = bridge.autopilot.setpoint
    # heading east (ENU yaw 0): forward is +x ENU, right is -y ENU
    np.testing.assert_allclose(sp.pos_m[:2], [st.pos_m[0] + 1.0, st.pos_m[1] - 0.5], atol=1e-6)


def test_command_int_gets_the_same_acks(bridge) -> None:  # type: ignore[no-untyped-def]
    got: list[Any] = []
    parser = M.MAVLink(None)
    on = bridge.face.links[0]
    on.send_bytes = lambda buf: got.extend(parser.parse_buffer(buf) or [])  # type: ignore[method-assign]
    for cmd in (M.MAV_CMD_SET_MESSAGE_INTERVAL, 31999):
        bridge.face.handle(on, M.MAVLink_command_int_message(
            1, 1, 0, cmd, 0, 0, M.MAVLINK_MSG_ID_ATTITUDE, 1e5, 0, 0, 0, 0, 0.0))
    assert [(m.command, m.result) for m in got if m.get_type() == "COMMAND_ACK"] == [
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED), (31999, M.MAV_RESULT_UNSUPPORTED)]


def test_offboard_loss_lands_when_so_configured_and_a_crash_refuses_arming(bridge) -> None:  # type: ignore[no-untyped-def]
    from hil_bridge.autopilot import OffboardSetpoint
    from hil_bridge.body import Contact
    from hil_bridge.modes import Mode

    ap = bridge.autopilot
    assert ap.params.set("COM_OBL_ACT", 0) is None               # 0: land
    st = bridge.physics.state()
    ap.mode = Mode.OFFBOARD
    ap.offboard_setpoint(OffboardSetpoint("pos", st.t_s - 2.0, pos_m=st.pos_m.copy()))
    ap.update(st, [])
    assert ap.mode is Mode.AUTO_LAND and any("landing" in text for _, text in ap.messages)
    ap.update(st, [Contact("pole", 2.0)])                        # hits an obstacle
    assert ap.crashed and not ap.armed
    assert ap.arm(st.t_s) is not None                            # refused: crashed


def test_state_messages_carry_the_frame_conversions_and_share_datagrams(bridge) -> None:  # type: ignore[no-untyped-def]
    """The face's scalar NED forms equal companion.core.frames'; frames due together leave in one datagram."""
    from companion.core import frames
    from hil_bridge.mavlink_link import MAX_PAYLOAD

    for _ in range(30):
        bridge.step()
    st = bridge.physics.state()
    p, v, q, w = bridge.face.ned(st)
    est_pos, est_vel = bridge.autopilot.estimate(st)      # the autopilot reports its estimate (px4: with errors)
    np.testing.assert_allclose(p, frames.enu_to_ned(np.array(est_pos) - bridge.autopilot.home_m), atol=1e-12)
    np.testing.assert_allclose(v, frames.enu_to_ned(np.array(est_vel)), atol=1e-12)
    assert 0 < np.linalg.norm(np.array(est_pos) - st.pos_m) < 0.5           # an estimate, not the truth
    np.testing.assert_allclose(q, frames.quat_enu_flu_to_ned_frd(st.quat), atol=1e-12)
    np.testing.assert_allclose(w, frames.flu_to_frd(st.rates_rad_s), atol=1e-12)
    datagrams: list[bytes] = []
    on = bridge.face.links[0]
    on.send_bytes = datagrams.append  # type: ignore[method-assign]
    for _ in range(48):                    # 0.2 s: state at 50 Hz, a scan at 20 Hz, the slower streams
        bridge.step()
    parser = M.MAVLink(None)
    per_datagram = [[m.get_type() for m in parser.parse_buffer(d) or []] for d in datagrams]
    assert all(len(d) <= MAX_PAYLOAD for d in datagrams)
    assert sum(len(t) for t in per_datagram) > len(datagrams)             # some share a datagram
    assert any({"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"} <= set(t) for t in per_datagram)
    assert not any("BAD_DATA" in t for t in per_datagram)


@pytest.mark.parametrize("lockstep", [False, True])
def test_scans_leave_in_their_own_step_and_other_frames_wait_for_the_next_state_only_in_lockstep(
        lockstep: bool) -> None:
    """A scan between two states goes out in its own step either way (in lockstep the client then takes it in
    while the bridge simulates on, not on the answer's critical path), ahead of the next state as before; a
    stream off the state grid waits for the next state in lockstep only."""
    links = (LinkConfig("offboard", free_port(), free_port(), lockstep_client=True),)
    cfg = replace(BridgeConfig(ground_truth=None, spawn="start", lockstep=lockstep), links=links)
    b = Bridge.create(cfg.validate())
    try:
        datagrams: list[tuple[float, list[str]]] = []
        parser = M.MAVLink(None)
        on = b.face.links[0]
        on.set_interval(M.MAVLINK_MSG_ID_SYS_STATUS, 0.03, 0.0)     # due at .03, .06, .09, ... (steps 8, 15, 22)
        on.send_bytes = lambda buf: datagrams.append(  # type: ignore[method-assign]
            (b.clock.t_s, [m.get_type() for m in parser.parse_buffer(buf) or []]))
        for _ in range(48):                                   # 0.2 s: scans at 0.05, 0.10, 0.15
            b.step()
            b.clock.granted_s = b.clock.t_s + 1.0             # no client here: keep the lockstep clock open
        with_scan = [(t, types) for t, types in datagrams if "OBSTACLE_DISTANCE" in types]
        assert len(with_scan) == 4                            # 0.0, 0.05, 0.10, 0.15
        for k, (t, types) in enumerate(with_scan):
            if k % 2 == 0:                                    # 0.0, 0.10: taken in the same step as a state
                assert "LOCAL_POSITION_NED" in types and round(t * 240) == 24 * (k // 2)
                assert types.index("LOCAL_POSITION_NED") < types.index("OBSTACLE_DISTANCE")
            else:                                             # 0.05, 0.15: in its own step, before .06/.16's state
                assert round(t * 240) == 24 * (k // 2) + 12 and "LOCAL_POSITION_NED" not in types
        status = [(round(t * 240), types) for t, types in datagrams if "SYS_STATUS" in types]
        first_step, first_types = status[1]                   # due at 0.03 (step 8), between the states at 5 and 10
        if lockstep:
            assert first_step == 10 and "LOCAL_POSITION_NED" in first_types
        else:
            assert first_step == 8 and "LOCAL_POSITION_NED" not in first_types
    finally:
        b.close()
