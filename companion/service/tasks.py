"""The service's background tasks, under one TaskGroup (Service.run): heartbeats, the timer tick for a quiet
state stream, stream and parameter requests, the autopilot watch; the hand-back on a clean stop; and Zenoh's
opening before the first tick (open_telemetry)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import TYPE_CHECKING

import numpy as np

from companion.core.compat import TaskGroup
from companion.service.decision import POSITION
from companion.service.engager import Phase
from companion.service.inbox import ImageInbox
from companion.service.peers import PeerInbox

if TYPE_CHECKING:
    from companion.core.camera import Intrinsics
    from companion.service.service import Service

log = logging.getLogger("companion")
STOP_HOLD_WAIT_S = 1.0      # on a clean stop, how long to wait for the autopilot to take its hold mode
STOP_BRAKE_S = 3.0          # on a clean stop, how long the service itself brakes before handing over
STOP_SPEED_MPS = 0.2        # slow enough to hand over to the autopilot's hold
PEERS_START_WAIT_S = 60.0   # lockstep fleet: how long the first state waits for the named peers' sessions
ZENOH_PEER_WAIT_S = 5.0     # how long Zenoh may take to reach a router or peer before the service warns


async def open_telemetry(svc: Service) -> None:
    """Open Zenoh (telemetry, goals, range images, a fleet's peers) before the link starts: its range images
    are subscribed to before the first state is answered (however long Zenoh takes to open, no tick runs
    before), and nothing is awaited between the link's start and run()'s tasks, as without Zenoh."""
    from companion.telemetry.zenoh_link import ZenohTelemetry

    cfg = svc.cfg
    loop = asyncio.get_running_loop()
    peers = svc.pilot.peers
    on_peer = svc.hear_peer if peers is not None else None
    if cfg.lockstep:              # images and peers' states fold in by stamp (ImageInbox, PeerInbox)
        svc.view.images = ImageInbox()
        if peers is not None:
            peers.inbox = PeerInbox(cfg.fleet.peers)
    depth = cfg.perception.depth
    camera = svc.view.depth       # (Service made it: its frames are placed with the poses kept since)

    def camera_info(intr: Intrinsics) -> None:
        if camera is not None:
            camera.intr = intr

    tel = await asyncio.to_thread(ZenohTelemetry, cfg.telemetry, cfg.vehicle, loop, svc.set_goal,
                                  svc.view.range_image, svc.bad_input, on_peer, svc.view.images,
                                  peers.inbox if peers is not None else None, depth, svc.view.depth_image,
                                  camera_info)
    svc.recorder.telemetry = tel
    if cfg.lockstep and peers is not None and cfg.fleet.peers:   # a SITL fleet starts together
        missing = await asyncio.to_thread(tel.wait_for_peers, cfg.fleet.peers, PEERS_START_WAIT_S)
        if missing:
            log.warning("fleet peers %s not up after %.0f s; starting without waiting for them", missing,
                        PEERS_START_WAIT_S)


async def serve(svc: Service, stop: asyncio.Event) -> None:
    """Run the tasks until `stop` is set; then cancel them and (a clean stop) hand back to the autopilot, and
    close. A task that fails ends the group with its error (the others are cancelled) and skips the hand-back."""
    try:
        async with TaskGroup() as tg:
            tasks = [tg.create_task(heartbeats(svc, stop)), tg.create_task(ticks(svc, stop)),
                     tg.create_task(request_streams(svc, stop)), tg.create_task(watch_autopilot(svc, stop)),
                     tg.create_task(watch_zenoh(svc, stop))]
            await stop.wait()
            for task in tasks:
                task.cancel()
        await hand_back(svc)
    finally:
        svc.close()


async def hand_back(svc: Service) -> None:
    """A clean stop (SIGTERM, systemctl stop) while commanding: first brake under the service's own command
    (each tick a zero velocity, so nothing coasts on toward an obstacle while a mode change is pending) until
    the vehicle is slower than STOP_SPEED_MPS, for at most STOP_BRAKE_S; then ask the autopilot for its hold
    mode (PX4 AUTO.LOITER, ArduCopter BRAKE) and keep a hold setpoint streaming until it reports that mode,
    for at most STOP_HOLD_WAIT_S; then go quiet. Without this PX4 takes the silence for offboard loss and does
    whatever COM_OBL_RC_ACT says. On a crash the autopilot's own failsafe remains the net."""
    v, d = svc.view, svc.view.dialect
    if d is None or not v.offboard or svc.phase is Phase.RELEASED or svc.cfg.lockstep:
        return                                    # (lockstep SITL stops with its bridge)
    speed = float(np.hypot(v.vel_mps[0], v.vel_mps[1]))
    if speed > STOP_SPEED_MPS:
        log.info("stopping: braking from %.2f m/s before handing over", speed)
        svc.stopping = True                       # each tick now sends the brake (Service._tick)
        deadline = time.monotonic() + STOP_BRAKE_S
        while time.monotonic() < deadline and float(np.hypot(v.vel_mps[0], v.vel_mps[1])) > STOP_SPEED_MPS:
            await asyncio.sleep(0.05)
            if time.monotonic() - svc._last_tick_wall >= 2.0 / svc.cfg.rate_hz:
                svc.tick()                        # the state stream is quiet: the brake goes out anyway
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


async def watch_zenoh(svc: Service, stop: asyncio.Event) -> None:
    """Warn when Zenoh reaches no router or peer (ZENOH_PEER_WAIT_S after start, and whenever it loses the
    last one): the service's Zenoh endpoints are explicit (no multicast scouting), so without a `zenohd` or a
    peer listening there telemetry goes nowhere and goals and range images never arrive. Said again, at INFO,
    once one is reached."""
    tel = svc.recorder.telemetry
    if tel is None:
        await stop.wait()
        return
    cfg, warned = svc.cfg.telemetry, False
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), ZENOH_PEER_WAIT_S)
    while not stop.is_set():
        n = tel.reached()
        if n == 0 and not warned:
            log.warning("Zenoh reaches no router or peer (telemetry.connect=%s, listen=%s): telemetry goes nowhere "
                        "and no goal or range image can arrive; run zenohd there, or point telemetry.connect at "
                        "one", list(cfg.connect), list(cfg.listen))
        elif n and warned:
            log.info("Zenoh reaches %d router(s) or peer(s)", n)
        warned = n == 0
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), ZENOH_PEER_WAIT_S)


async def request_streams(svc: Service, stop: asyncio.Event) -> None:
    """Ask for the dialect's streams and parameters, never again for one refused, and report the input
    dropped (companion.mavlink.streams)."""
    if svc.cfg.lockstep:       # the tick runs them on the vehicle's clock (StreamRequests.step)
        await stop.wait()
        return
    await svc.streams.run(stop)


async def ticks(svc: Service, stop: asyncio.Event) -> None:
    """Ticks run on each state message (Service.receive); this timer ticks only when the state stream is
    quiet for 1.5 periods, so the stale-state failsafe and the link check still run on time."""
    period = 1.0 / svc.cfg.rate_hz
    if svc.cfg.lockstep:       # the vehicle's clock stops with its messages: nothing to time out
        await stop.wait()
        return
    while not stop.is_set():
        await asyncio.sleep(period / 2)
        if time.monotonic() - svc._last_tick_wall >= 1.5 * period:
            svc.tick()
