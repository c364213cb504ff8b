"""Range handlers only store what arrived; the tick folds it into the tracker (VehicleView.fuse), each message
placed with the pose and stamped with the time it had on arrival, so the tracker a tick sees is the one folding
on arrival gave. The store is bounded."""

from __future__ import annotations

import logging
import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.perception.tracker import Tracker, TrackerConfig
from companion.service.fusion import VehicleView
from companion.service.inbox import BACKLOG, MAX_PENDING
from tests.autopilot_helpers import PX4_OFFBOARD, Autopilot, config

_MAV = M.MAVLink(None, srcSystem=1, srcComponent=1)
_TRACKS = ("pos", "vel", "radius", "seen_s", "half_height", "ref_pos", "ref_s", "extent", "extent_s")


def _scan(ms: int, bins: dict[int, int]) -> Any:
    d = [4001] * 72
    for k, cm in bins.items():
        d[k] = cm
    return M.MAVLink_obstacle_distance_message(ms * 1000, 0, d, 5, 10, 4000, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)


def test_a_range_message_is_only_stored_until_the_tick_folds_it_in(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    for _ in range(5):
        ap.step()
    v = ap.view
    assert len(v.tracker.pos) == 0
    ap.feed(_scan(ap.ms, {0: 200}))                        # an obstacle 2 m ahead (east: heading 0)
    assert len(v.tracker.pos) == 0 and "scan" not in v.points     # stored, not yet folded in
    assert len(v.pending) == 1 and v.range_t == ap.svc.now()      # ... but stamped: range data said something
    sent = ap.svc.tick()
    assert len(v.pending) == 0 and len(v.tracker.pos) == 1
    assert sent is not None and sent.inputs is not None
    near = sent.inputs.obstacles.pos_m                     # what the tick's planner was given: the obstacle
    assert len(near) == 1 and abs(float(near[0, 0]) - 2.0) < 0.5 and abs(float(near[0, 1])) < 0.2


def test_the_tick_runs_on_a_state_once_fusion_has_stored_it(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    ap.step()
    ticks = ap.svc.stats.ticks
    state = _MAV.decode(bytearray(M.MAVLink_local_position_ned_message(ap.ms + 20, 0.0, 0.0, -1.0, 0, 0, 0)
                                  .pack(_MAV)))
    assert ap.view.handle(state) is True and ap.svc.stats.ticks == ticks     # fusion stores; it does not tick
    ap.ms += 40
    ap.step()                                              # through the link: Service.receive ticks on it
    assert ap.svc.stats.ticks == ticks + 1


def _stream() -> list[tuple[float, Any]]:
    """(clock s, message): the vehicle moving and turning while scans, a burst of sectors (split by a state)
    and 3-D points arrive between its states, so that a message's pose is not the pose at the next tick."""
    out: list[tuple[float, Any]] = []
    for k in range(12):
        ms = 100 * k + 20
        yaw = 0.05 * k
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        out.append((ms / 1000, M.MAVLink_attitude_quaternion_message(ms, *q, 0, 0, 0)))
        out.append((ms / 1000, M.MAVLink_local_position_ned_message(ms, 0.1 * k, 0.02 * k, -1.0, 1.0, 0.2, 0)))
        out.append(((ms + 5) / 1000, _scan(ms + 5, {0: 300 - 5 * k, 1: 300 - 5 * k, 20: 250})))
        for o in range(8):                                 # ArduPilot's sectors, 1 ms apart, a state among them
            t = ms + 30 + o
            if o == 4:
                out.append((t / 1000, M.MAVLink_local_position_ned_message(t, 0.1 * k + 0.03, 0.02 * k, -1.0,
                                                                          1.0, 0.2, 0)))
            cm = 150 if o in (2, 3) else 2000
            out.append((t / 1000, M.MAVLink_distance_sensor_message(t, 20, 2000, cm, M.MAV_DISTANCE_SENSOR_LASER,
                                                                    10 + o, o, 0)))
        for i in range(3):                                 # a 3-D scan's points
            t = ms + 60 + i
            out.append((t / 1000, M.MAVLink_obstacle_distance_3d_message(t, 0, M.MAV_FRAME_BODY_FRD, i, 2.0,
                                                                         -0.5 + 0.5 * i, -0.2, 0.1, 20)))
    return [(t, _MAV.decode(bytearray(m.pack(_MAV)))) for t, m in out]


def test_folding_at_the_tick_gives_the_tracker_folding_on_arrival_gave() -> None:
    """One view folds after every message (as on arrival), the other only at each state's tick: at every tick
    the two trackers and the GNN's points are the same to the bit."""
    clock = [0.0]
    on_arrival = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: clock[0])
    at_tick = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: clock[0])
    ticks = 0
    for t, m in _stream():
        clock[0] = t
        on_arrival.handle(m)
        on_arrival.fuse(t)
        if at_tick.handle(m):
            at_tick.fuse(t)
            ticks += 1
            for name in _TRACKS:
                assert np.array_equal(getattr(on_arrival.tracker, name), getattr(at_tick.tracker, name),
                                      equal_nan=True), (t, name)
            assert on_arrival.points.keys() == at_tick.points.keys()
            for key, (pts, seen) in on_arrival.points.items():
                assert np.array_equal(pts, at_tick.points[key][0]) and seen == at_tick.points[key][1], (t, key)
    assert ticks == 24 and len(at_tick.tracker.pos) >= 3
    assert {"scan", "sector", "3d"} <= at_tick.points.keys() and sum(at_tick.dropped.values()) == 0


def test_the_store_is_bounded_and_a_flood_drops_the_oldest_counted(caplog: pytest.LogCaptureFixture) -> None:
    clock = [0.02]
    v = VehicleView(1, 1, Tracker(TrackerConfig()), lambda: clock[0], pending=deque(maxlen=4))
    state = _MAV.decode(bytearray(M.MAVLink_local_position_ned_message(20, 0.0, 0.0, -1.0, 0, 0, 0).pack(_MAV)))
    v.handle(state)
    with caplog.at_level(logging.WARNING, logger="companion"):
        for k in range(10):                                # ten scans, no tick: the oldest six go
            clock[0] = 0.02 + 0.01 * k
            v.handle(_MAV.decode(bytearray(_scan(20 + 10 * k, {0: 200}).pack(_MAV))))
    assert len(v.pending) == 4 and v.dropped[BACKLOG] == 6
    assert sum("faster than the tick" in r.getMessage() for r in caplog.records) == 1     # said once, counted
    v.fuse(clock[0])
    assert len(v.pending) == 0 and v.tracker.seen_s.tolist() == [clock[0]]     # the newest folded in


def test_the_default_store_holds_at_most_max_pending(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path))
    ap.heartbeat(PX4_OFFBOARD)
    ap.step()
    for _ in range(MAX_PENDING + 10):                      # a flood of range messages and no state to tick on
        ap.scan([200] * 72)
    assert len(ap.view.pending) == MAX_PENDING and ap.view.dropped[BACKLOG] == 10
    ap.step()
    assert len(ap.view.pending) == 0
