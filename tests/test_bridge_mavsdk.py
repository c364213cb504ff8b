"""MAVSDK 4 (the real third-party client, native in-process binding) flies the bridge as a PX4 vehicle."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode

from hil_bridge.bridge import Bridge
from tests.bridge_helpers import running_bridge

T = TypeVar("T")


async def _until(stream: AsyncIterator[T], cond: Callable[[T], bool], timeout: float) -> T:
    async def scan() -> T:
        async for item in stream:
            if cond(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(scan(), timeout)


async def _condition(check: Callable[[], bool], timeout: float) -> None:
    """Wait on a condition of the bridge itself (polled on the event loop)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not check():
        assert loop.time() < end, "condition not met in time"
        await asyncio.sleep(0.02)


async def _mission(port: int, bridge: Bridge) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        health = await _until(tel.subscribe_health(),
                              lambda h: h.is_armable and h.is_local_position_ok and h.is_global_position_ok, 10)
        seen["health"] = health
        await act.set_takeoff_altitude(1.0)
        seen["takeoff_alt"] = await act.get_takeoff_altitude()
        await act.arm()
        await _until(tel.subscribe_armed(), lambda a: a, 5)
        await act.takeoff()
        seen["in_air"] = await _until(tel.subscribe_in_air(), lambda a: a, 10)
        seen["hover"] = await _until(tel.subscribe_position_velocity_ned(),
                                     lambda p: abs(p.position.down_m + 1.0) < 0.1, 15)
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.0, 0.0))
        # as PX4, the bridge takes OFFBOARD only once setpoints have streamed for COM_OF_ENTRY_T (1 s)
        await _condition(bridge.autopilot.offboard_stream_ready, 5)
        await off.start()
        seen["mode"] = await _until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5)
        await off.set_position_ned(PositionNedYaw(2.0, 0.0, -1.0, 0.0))
        seen["target"] = await _until(
            tel.subscribe_position_velocity_ned(),
            lambda p: abs(p.position.north_m - 2.0) < 0.1 and abs(p.position.east_m) < 0.1
            and abs(p.velocity.north_m_s) < 0.1, 20)
        await act.land()
        await _until(tel.subscribe_in_air(), lambda a: not a, 15)
        seen["disarmed"] = await _until(tel.subscribe_armed(), lambda a: not a, 10)
    return seen


def test_mavsdk_arms_takes_off_flies_offboard_lands_and_disarms() -> None:
    with running_bridge(scenario="single-static") as (bridge, port):
        seen = asyncio.run(_mission(port, bridge))
        assert seen["takeoff_alt"] == 1.0
        assert seen["health"].is_armable and seen["in_air"]
        assert abs(seen["hover"].position.down_m + 1.0) < 0.1
        assert seen["mode"] == FlightMode.OFFBOARD
        assert abs(seen["target"].position.north_m - 2.0) < 0.1
        assert seen["disarmed"] is False
        assert not bridge.autopilot.armed and not bridge.autopilot.crashed
        # the bridge flew it: the vehicle stands 2 m north of where it started (ENU y)
        st = bridge.physics.state()
        assert abs(st.pos_m[1] - 2.0) < 0.15 and st.pos_m[2] < 0.1
