"""The service against a real-time hil_bridge over UDP: engage, then cut the bridge's state stream
mid-flight and measure how fast the service holds."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import load_service_config
from companion.service import Phase, Reason, Service
from tests.bridge_helpers import running_bridge

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


async def _fly_and_cut(port: int, bridge, tmp_path: Path) -> dict[str, float]:  # type: ignore[no-untyped-def]
    cfg = load_service_config(None, goal_m=(0.0, 5.0, 1.0), **{
        "mavlink.url": f"udpin:127.0.0.1:{port}", "engage.auto": True, "planner.preset": "sensed-apf-cc",
        "log.path": str(tmp_path / "flight.jsonl")})
    svc = await Service.create(cfg)
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    loop = asyncio.get_running_loop()
    try:
        end = loop.time() + 30
        while not (svc.phase is Phase.ENGAGED and svc.reason is Reason.OK and bridge.physics.state().pos_m[1] > 0.5):
            assert loop.time() < end, f"not engaged: phase {svc.phase}, reason {svc.reason}"
            await asyncio.sleep(0.01)
        t_cut = time.monotonic()
        link = bridge.face.links[0]
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            link.set_interval(mid, 0.0, bridge.clock.t_s)             # the state stream stops
        while svc.reason is not Reason.STATE_STALE:
            assert time.monotonic() - t_cut < 2.0, "no failsafe"
            await asyncio.sleep(0.005)
        reaction = time.monotonic() - t_cut
        await asyncio.sleep(0.2)
        sp = bridge.autopilot.setpoint
        return {"reaction_s": reaction, "hold_speed": float(abs(sp.vel_mps).max()) if sp.vel_mps is not None else 0.0,
                "kind_pos": float(sp.kind == "pos")}
    finally:
        stop.set()
        await task


def test_stream_cut_makes_the_service_hold_within_half_a_second(tmp_path: Path) -> None:
    with running_bridge(scenario="single-static", params=(("MIS_TAKEOFF_ALT", 1.0),)) as (bridge, port):
        out = asyncio.run(_fly_and_cut(port, bridge, tmp_path))
    assert out["reaction_s"] <= 0.5, out
    assert out["kind_pos"] == 1.0 and out["hold_speed"] == 0.0        # a position hold, no velocity
