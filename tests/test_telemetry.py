"""Zenoh on the service side: telemetry out at a bounded rate, goal and range image in, bad payloads dropped."""

from __future__ import annotations

import asyncio
import json
import math
import socket
from pathlib import Path

import numpy as np
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.mavlink.link import FakeLink
from companion.service import Service
from companion.telemetry.zenoh_link import parse_goal
from companion.wire import RangeImage, range_image_key, zenoh_config


def _tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _scenario(tmp_path: Path) -> dict[str, object]:
    port = _tcp_port()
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
        ranges = np.full((36, 72), np.nan)
        ranges[18, 0] = 2.0                       # one return dead ahead, at the horizon
        peer.put(range_image_key("zt"), RangeImage(0.0, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                                   ranges).encode())
        await until(lambda: svc.view.received["range_image"] == 1)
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
