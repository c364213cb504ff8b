"""Zenoh on the service side: telemetry out at a bounded rate, goal and range image in, bad payloads dropped."""

from __future__ import annotations

import asyncio
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.core.wire import RangeImage, range_image_key, zenoh_config
from companion.mavlink.fake import FakeLink
from companion.service import Service
from companion.telemetry.zenoh_link import TelemetryConfig, ZenohTelemetry, parse_goal
from tests.bridge_helpers import free_tcp_port


async def _scenario(tmp_path: Path) -> dict[str, object]:
    port = free_tcp_port()
    cfg = load_service_config(None, lockstep=True, vehicle="zt", goal_m=(0.0, 5.0, 1.0), **{
        "log.path": str(tmp_path / "f.jsonl"), "telemetry.enabled": True,
        "telemetry.listen": (f"tcp/127.0.0.1:{port}",), "telemetry.connect": ()})
    link = FakeLink()
    svc = await Service.create(cfg, link)
    peer = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    got: list[dict[str, object]] = []
    peer.declare_subscriber("companion/zt/state", lambda s: got.append(json.loads(bytes(s.payload.to_bytes()))))
    loop = asyncio.get_running_loop()

    async def until(cond, timeout: float = 5.0) -> None:  # type: ignore[no-untyped-def]
        end = loop.time() + timeout
        while not cond():
            assert loop.time() < end
            await asyncio.sleep(0.01)

    try:
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        link.feed(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3).pack(enc))
        ms = 0
        for _ in range(200):                      # 4 s of 50 Hz state with empty scans
            ms += 20
            link.feed(M.MAVLink_obstacle_distance_message(ms * 1000, 0, [4001] * 72, 5, 10, 4000, 5.0, 0.0,
                                                          M.MAV_FRAME_BODY_FRD).pack(enc))
            link.feed(M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0, 0, 0).pack(enc))
            await asyncio.sleep(0)
        await until(lambda: len(got) >= 10)
        peer.put("companion/zt/goal", b'{"goal_m": [3.0, 4.0, 1.5]}')
        await until(lambda: svc.goal is not None and svc.goal[0] == 3.0)
        peer.put("companion/zt/goal", b'{"goal_m": [1, "x"]}')
        await until(lambda: svc.view.dropped["zenoh"] == 1)
        peer.put("companion/zt/goal", b'{"goal_m": [0, 1e9, 1]}')          # beyond goal_max_dist_m: refused
        await until(lambda: svc.view.dropped["zenoh"] == 2)
        ranges = np.full((36, 72), np.nan)
        ranges[18, 0] = 2.0                       # one return dead ahead, at the horizon
        ms += 20
        peer.put(range_image_key("zt"), RangeImage(ms / 1000, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                                   ranges).encode())
        assert svc.view.images is not None        # lockstep: the image waits for the scan taken with it
        await until(lambda: svc.view.images.arrived == 1)
        assert svc.view.received["range_image"] == 0
        link.feed(M.MAVLink_obstacle_distance_message(ms * 1000, 0, [4001] * 72, 5, 10, 4000, 5.0, 0.0,
                                                      M.MAV_FRAME_BODY_FRD).pack(enc))
        await until(lambda: svc.view.received["range_image"] == 1)
        svc.view.fuse(svc.now())                  # as the next tick: the image and its scan into the tracker
        obs = svc.view.tracker.obstacles(svc.now(), 1.0)
        return {"n_state": len(got), "t": [g["t_s"] for g in got], "goal": svc.goal.tolist(),
                "obstacles": obs.pos_m.tolist()}
    finally:
        peer.close()
        svc.close()


def test_zenoh_telemetry_goal_and_range_image(tmp_path: Path) -> None:
    out = asyncio.run(_scenario(tmp_path))
    t = np.array(out["t"])
    assert np.min(np.diff(t)) >= 0.1 - 1e-9              # bounded: 10 Hz at most
    assert out["goal"] == [3.0, 4.0, 1.5]
    near = [p for p in out["obstacles"] if abs(p[0] - 2.0) < 0.3 and abs(p[1]) < 0.3]   # 2 m east, heading 0
    assert near, out["obstacles"]


def test_goal_payload_validation() -> None:
    np.testing.assert_array_equal(parse_goal(b'{"goal_m": [1, 2, 3]}'), [1, 2, 3])
    for bad in (b"nope", b'{"goal": [1, 2, 3]}', b'{"goal_m": [1, 2]}', b'{"goal_m": [1, 2, NaN]}'):
        try:
            parse_goal(bad)
        except ValueError as e:
            assert "goal" in str(e)
        else:
            raise AssertionError(f"{bad!r} accepted")
    assert math.isfinite(float(parse_goal(b'{"goal_m": [0, 0, 0]}')[2]))


def test_goals_beyond_the_configured_bounds_are_refused_in_one_line() -> None:
    cfg = TelemetryConfig(goal_max_dist_m=50.0, goal_box_m=(("z_min", 0.5), ("z_max", 4.0), ("x_max", 10.0)))
    np.testing.assert_array_equal(parse_goal(b'{"goal_m": [3, 4, 1.5]}', cfg), [3, 4, 1.5])
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no RuntimeWarning (overflow) may leak
        for bad, why in ((b'{"goal_m": [0, 1e9, 1]}', "goal_max_dist_m"),
                         (b'{"goal_m": [1e308, 1e308, 1]}', "from home"),
                         (b'{"goal_m": [0, 0, 0.1]}', "z_min"), (b'{"goal_m": [12, 0, 1]}', "x_max"),
                         (b'{"goal_m": [1' + b"0" * 400 + b', 0, 1]}', "goal payload"),
                         (b"[" * 100_000, "goal payload"), (b'{"goal_m": [' + b"1," * 10_000 + b"1]}", "3 finite")):
            with pytest.raises(ValueError, match=why) as err:
                parse_goal(bad, cfg)
            assert "\n" not in str(err.value) and len(str(err.value)) < 300
    assert parse_goal(b'{"goal_m": [0, 150, 1]}') is not None          # default bound: 200 m
    for bad_cfg, field in ((TelemetryConfig(goal_max_dist_m=math.inf), "goal_max_dist_m"),
                           (TelemetryConfig(goal_box_m=(("w_min", 1.0),)), "w_min"),
                           (TelemetryConfig(goal_box_m=(("x_min", 2.0), ("x_max", 1.0))), "x_min"),
                           (TelemetryConfig(zenoh_config_file="/nonexistent.json5"), "zenoh_config_file"),
                           (TelemetryConfig(connect=("127.0.0.1:7447",)), "endpoint"),
                           (TelemetryConfig(listen=("http://127.0.0.1:80",), connect=()), "endpoint")):
        with pytest.raises(ValueError, match=field):
            bad_cfg.validate()


def _zenoh_login(port: int, user: str | None, password: str = "") -> zenoh.Session:
    conf = zenoh_config(connect=[f"tcp/127.0.0.1:{port}"])
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(conf)


async def _acl_scenario(tmp_path: Path) -> dict[str, object]:
    users = tmp_path / "users.txt"
    users.write_text("operator:op-secret\nsensor:sensor-secret\n")
    acl = tmp_path / "acl.json5"
    acl.write_text((Path(__file__).parents[1] / "deploy" / "zenoh-acl.json5").read_text()
                   .replace("/etc/companion/zenoh-users.txt", str(users)))
    port = free_tcp_port()
    cfg = load_service_config(None, lockstep=True, vehicle="av", goal_m=(0.0, 5.0, 1.0), **{
        "log.path": str(tmp_path / "f.jsonl"), "telemetry.enabled": True, "telemetry.connect": (),
        "telemetry.listen": (f"tcp/127.0.0.1:{port}",), "telemetry.zenoh_config_file": str(acl)})
    svc = await Service.create(cfg, FakeLink())
    operator, sensor, anonymous = (_zenoh_login(port, "operator", "op-secret"),
                                   _zenoh_login(port, "sensor", "sensor-secret"), _zenoh_login(port, None))
    status: dict[str, list[object]] = {"operator": [], "anonymous": []}
    for name, peer in (("operator", operator), ("anonymous", anonymous)):
        peer.declare_subscriber("companion/av/status", lambda s, n=name: status[n].append(1))
    alive: list[str] = []           # the service's presence token reaches a logged-in peer through the ACL
    operator.liveliness().declare_subscriber("companion/*/alive", lambda s: alive.append(str(s.key_expr)),
                                             history=True)
    loop = asyncio.get_running_loop()

    async def until(cond, act, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
        """Repeat `act` until `cond` holds (a peer's first puts may go out before its routes are up)."""
        end = loop.time() + timeout
        while not cond():
            assert loop.time() < end
            act()
            await asyncio.sleep(0.05)

    def sensor_puts() -> None:    # a goal, then an image, in order on one session: the image shows it got through
        sensor.put("companion/av/goal", b'{"goal_m": [9.0, 9.0, 1.0]}')
        sensor.put(range_image_key("av"), image)

    try:
        ranges = np.full((4, 8), np.nan)
        image = RangeImage(0.0, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), ranges).encode()
        assert svc.view.images is not None        # lockstep: images wait there for their scan
        await until(lambda: svc.view.images.arrived > 0, sensor_puts)
        anonymous.put("companion/av/goal", b'{"goal_m": [8.0, 8.0, 1.0]}')
        await until(lambda: svc.goal is not None and svc.goal[0] == 3.0,
                    lambda: operator.put("companion/av/goal", b'{"goal_m": [3.0, 4.0, 1.5]}'))
        await until(lambda: len(status["operator"]) > 0, lambda: svc.telemetry.status("ping"))
        await until(lambda: "companion/av/alive" in alive, lambda: None)
        return {"goal": svc.goal.tolist(), "dropped": svc.view.dropped["zenoh"],
                "anonymous_status": len(status["anonymous"]), "operator_status": len(status["operator"])}
    finally:
        for s in (operator, sensor, anonymous):
            s.close()
        svc.close()


def test_only_named_peers_may_put_goals_under_the_deploy_acl(tmp_path: Path) -> None:
    out = asyncio.run(_acl_scenario(tmp_path))
    assert out["goal"] == [3.0, 4.0, 1.5], out             # the operator's, never the sensor's or a stranger's
    assert out["dropped"] == 0                            # refused by Zenoh itself, before the service saw it
    assert out["operator_status"] > 0 and out["anonymous_status"] == 0, out


def test_telemetry_never_raises_into_the_tick(tmp_path: Path) -> None:
    """Zenoh closes its sessions on SIGINT before the service shuts down; JSON cannot carry inf."""
    port = free_tcp_port()
    cfg = TelemetryConfig(enabled=True, listen=(f"tcp/127.0.0.1:{port}",), connect=())
    loop = asyncio.new_event_loop()
    tel = ZenohTelemetry(cfg, "cl", loop, lambda g: None, lambda i: None, lambda s: None)
    state = VehicleState.at(np.zeros(3))
    none = Obstacles()
    sp = Setpoint(np.array([0.0, math.inf, 1.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    tel.tick(0.0, state, none, sp, "ok")
    assert tel.skipped == 1 and tel.failed == 0
    tel.close()
    tel.tick(1.0, state, none, None, "ok")
    tel.status("arrived")
    loop.close()
    assert tel.failed == 3
