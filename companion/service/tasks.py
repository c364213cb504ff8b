"""The service's background tasks, under one TaskGroup (Service.run): heartbeats, the timer tick for a quiet
state stream, stream and parameter requests, the autopilot watch; and the hand-back on a clean stop."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import TYPE_CHECKING

import numpy as np

from companion.service.decision import POSITION
from companion.service.engager import Phase

if TYPE_CHECKING:
    from companion.service.service import Service

log = logging.getLogger("companion")
STOP_HOLD_WAIT_S = 1.0      # on a clean stop, how long to wait for the autopilot to take its hold mode


class _Stop(Exception):
    pass


async def serve(svc: Service, stop: asyncio.Event) -> None:
    """Run the tasks until `stop` is set; then (a clean stop) hand back to the autopilot, and close."""
    try:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(heartbeats(svc, stop))
            tg.create_task(ticks(svc, stop))
            tg.create_task(request_streams(svc, stop))
            tg.create_task(watch_autopilot(svc, stop))
            await stop.wait()
            raise _Stop
    except* _Stop:
        await hand_back(svc)
    finally:
        svc.close()


async def hand_back(svc: Service) -> None:
    """A clean stop (SIGTERM, systemctl stop) while commanding: ask the autopilot for its hold mode (PX4
    AUTO.LOITER, ArduCopter BRAKE) and keep a hold setpoint streaming until it reports that mode, for at
    most STOP_HOLD_WAIT_S; then go quiet. Without this PX4 takes the silence for offboard loss (RTL by
    default). On a crash the autopilot's own failsafe remains the net."""
    v, d = svc.view, svc.view.dialect
    if d is None or not v.offboard or svc.phase is Phase.RELEASED or svc.cfg.lockstep:
        return                                    # (lockstep SITL stops with its bridge)
    name = d.custom_mode_name(d.hold_mode)
    log.info("stopping: asking the autopilot to hold (%s)", name)
    hold = svc.memory.hold_m if svc.memory.hold_m is not None else v.pos_m.copy()
    deadline = time.monotonic() + STOP_HOLD_WAIT_S
    while time.monotonic() < deadline:
        with contextlib.suppress(Exception):
            svc.commander.set_mode(d, d.hold_mode)
            svc.send_setpoint(hold, np.zeros(3), POSITION)
        await asyncio.sleep(0.1)
        if v.custom_mode == d.hold_mode:
            log.info("the autopilot holds in %s", name)
            svc.statustext(f"companion: stopped, vehicle in {name}")
            return
    log.warning("the autopilot did not take %s within %.1f s; its own offboard-loss action follows",
                name, STOP_HOLD_WAIT_S)


async def heartbeats(svc: Service, stop: asyncio.Event) -> None:
    period = 1.0 / svc.cfg.mavlink.heartbeat_hz
    while not stop.is_set():
        svc.commander.heartbeat()
        await asyncio.sleep(period)


async def watch_autopilot(svc: Service, stop: asyncio.Event) -> None:
    """Say (log and systemd STATUS) every few seconds while the autopilot is not heard, once when it is."""
    while not stop.is_set():
        v, d = svc.view, svc.view.dialect
        quiet_s = svc.now() - v.autopilot_t
        fresh = d is not None and (svc.cfg.lockstep or quiet_s <= svc.cfg.failsafe.link_timeout_s)
        svc.autopilot_wait.poll(fresh, d.name if d is not None else "")
        await asyncio.sleep(1.0)


async def request_streams(svc: Service, stop: asyncio.Event) -> None:
    """Ask for the dialect's streams and parameters, never again for one refused, and report the input
    dropped (companion.mavlink.streams)."""
    if svc.cfg.lockstep:       # the tick runs them on the vehicle's clock (StreamRequests.step)
        await stop.wait()
        return
    await svc.streams.run(stop)


async def ticks(svc: Service, stop: asyncio.Event) -> None:
    """Ticks run on each state message (see create); this timer ticks only when the state stream is
    quiet for 1.5 periods, so the stale-state failsafe and the link check still run on time."""
    period = 1.0 / svc.cfg.rate_hz
    if svc.cfg.lockstep:       # the vehicle's clock stops with its messages: nothing to time out
        await stop.wait()
        return
    while not stop.is_set():
        await asyncio.sleep(period / 2)
        if time.monotonic() - svc._last_tick_wall >= 1.5 * period:
            svc.tick()
