"""Lockstep range images (Zenoh) fold in with the MAVLink scan taken with them, whenever Zenoh delivers them.

SITL's apf-cc-3d flights differed from run to run (and now and then collided) because a range image was folded
into the tracker when it happened to arrive, so the tick on one state saw it in one run and only the next tick
in another. Here the same MAVLink stream is handled with the images put at different moments: before any of it,
or from another thread only once the scan they belong to waits for them. Every tick must see the same tracks.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core.wire import RangeImage
from companion.perception.tracker import Tracker, TrackerConfig
from companion.service.fusion import VehicleView
from companion.service.inbox import ImageInbox

STATE_MS, SCAN_MS, END_MS = 20, 50, 300
_MAV = M.MAVLink(None, srcSystem=1, srcComponent=1)


def _msg(m: M.MAVLink_message) -> M.MAVLink_message:
    return _MAV.decode(bytearray(m.pack(_MAV)))


def _stream() -> list[M.MAVLink_message]:
    """The bridge's order: a state at every 20 ms, a scan every 50 ms; a scan's frames follow the state of its
    step, else they wait for the next state's datagram."""
    out = []
    for ms in range(0, END_MS + 1, 5):
        if ms % STATE_MS == 0:
            out.append(_msg(M.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)))
        if ms % SCAN_MS == 0:
            out.append(_msg(M.MAVLink_obstacle_distance_message(ms * 1000, 0, [4001] * 72, 5, 10, 4000, 5.0, 0.0,
                                                                M.MAV_FRAME_BODY_FRD)))
    return out


def _images() -> list[RangeImage]:
    """One image per scan, each with its own return (2 m ahead, a little farther every scan)."""
    out = []
    for ms in range(0, END_MS + 1, SCAN_MS):
        ranges = np.full((36, 72), np.nan)
        ranges[18, 0] = 2.0 + ms / 1000.0
        out.append(RangeImage(ms / 1000.0 + 1e-12, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]),
                              ranges))
    return out


Seen = list[tuple[int, list[list[float]], list[float]]]


def _handle(view: VehicleView, msgs: list[M.MAVLink_message], seen: Seen | None = None) -> None:
    """Each message handled; on each state the view is fused as the service's tick does (what it saw kept)."""
    for m in msgs:
        if view.handle(m):
            view.fuse(view.sim_ms / 1000.0)
            if seen is not None:
                seen.append((view.state_ms, view.tracker.pos.tolist(), view.tracker.seen_s.tolist()))


def _fly(late: bool) -> list[tuple[int, list[list[float]], list[float]]]:
    """What each tick saw of the tracker: (state stamp, track positions, when each track was seen)."""
    seen: Seen = []
    inbox = ImageInbox(wait_s=10.0)
    view = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: view.sim_ms / 1000.0, images=inbox)
    images = _images()
    feeder = None
    if late:      # Zenoh behind the MAVLink stream: each image only once its scan waits for it
        inbox.put(images[0])

        def feed() -> None:
            end = time.monotonic() + 10.0
            for k, img in enumerate(images[1:], 1):
                while not (inbox.waiting and inbox.waits == k):      # the k-th scan after the first waits
                    assert time.monotonic() < end, f"scan {k} never waited for its image"
                inbox.put(img)
        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
    else:         # Zenoh ahead of it: every image in before the first state
        for img in images:
            inbox.put(img)
    _handle(view, _stream(), seen)
    if feeder is not None:
        feeder.join(5.0)
        assert not feeder.is_alive()
    assert inbox.late == 0
    assert inbox.waits == (len(images) - 1 if late else 0)
    return seen


def test_a_tick_sees_the_images_of_the_scans_before_its_state_however_late_zenoh_delivers_them() -> None:
    early, late = _fly(late=False), _fly(late=True)
    assert early == late
    for stamp, _, seen_s in early:
        # the scans strictly before the state: a scan at the state's own step leaves after it
        newest = max((ms for ms in range(0, END_MS + 1, SCAN_MS) if ms < stamp), default=None)
        assert (max(seen_s) if seen_s else None) == (None if newest is None else newest / 1000.0), (stamp, seen_s)
    assert len(early[-1][1]) == 1                  # one obstacle, tracked from scan to scan


def test_a_scan_whose_image_never_comes_waits_once_and_then_goes_on_without_it() -> None:
    inbox = ImageInbox(wait_s=0.01)
    view = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: view.sim_ms / 1000.0, images=inbox)
    inbox.put(_images()[0])                        # the images stop after the first
    _handle(view, _stream())
    assert (inbox.waits, inbox.late) == (1, 1)     # the scan at 50 ms waited in vain; later ones did not wait
    assert view.received["range_image"] == 1
    late = _images()[2]                            # the publisher is back: scans wait for their images again
    inbox.put(late)
    assert [img.t_s for img in inbox.take(late.t_s)] == [late.t_s]
    assert inbox.waits == 1


def test_the_first_scan_waits_for_its_image_too() -> None:
    """Before any image has arrived a scan still waits for its own (the bridge publishes none before the client's
    subscription is in), so whether Zenoh's first image beat its scan changes nothing the ticks see."""
    inbox = ImageInbox(wait_s=10.0)
    view = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: view.sim_ms / 1000.0, images=inbox)
    first = _images()[0]

    def feed() -> None:
        end = time.monotonic() + 10.0
        while not (inbox.waiting and inbox.waits == 1):
            assert time.monotonic() < end, "the first scan did not wait for its image"
        inbox.put(first)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    _handle(view, _stream()[:3])                   # the state at 0 ms, the scan at 0 ms, the state at 20 ms
    feeder.join(5.0)
    assert (inbox.waits, inbox.late, view.received["range_image"]) == (1, 0, 1)
    assert view.tracker.seen_s.tolist() == [0.0]           # folded in at its scan, 0 ms
