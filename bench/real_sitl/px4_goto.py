"""PX4 flying to the goal on its own, no companion: the peer for the free course, on PX4's offboard link.

Arms, takes off (MAV_CMD_NAV_TAKEOFF to the goal's height above home), and once PX4 holds there sends one
MAV_CMD_DO_REPOSITION to the goal (PX4's Hold-mode "Go to": its own jerk-limited trajectory, flown on its own
estimate). Prints the lines px4_flight.py watches for: "-> engaged" when the reposition is sent, "arrived at
goal" when the estimate is within ARRIVE_M of the goal and slower than SLOW_MPS. It binds the port the service
would (127.0.0.1:14540); the obstacle feed's scans arrive there too and are ignored.

    python bench/real_sitl/px4_goto.py --goal 0 10 1.5
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

ARRIVE_M, SLOW_MPS = 0.3, 0.3
M_PER_DEG = math.radians(1.0) * 6371000.0        # PX4's map projection sphere, as px4_flight.py converts the truth


def say(text: str) -> None:
    print(f"{time.time():.3f} goto {text}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goal", type=float, nargs=3, required=True, metavar=("EAST", "NORTH", "UP"))
    ap.add_argument("--url", default="udpin:127.0.0.1:14540")
    ap.add_argument("--limit-s", type=float, default=200.0)
    a = ap.parse_args()
    ge, gn, gu = a.goal
    c = mavutil.mavlink_connection(a.url, source_system=245, source_component=190, dialect="common")
    t0 = time.time()
    origin = home_alt = pos = None
    armed, phase, last_cmd, mode = False, "wait", 0.0, 0
    while time.time() - t0 < a.limit_s:
        m = c.recv_match(blocking=True, timeout=0.2)
        now = time.time()
        if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            kind = m.get_type()
            if kind == "HEARTBEAT":
                armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                mode = m.custom_mode
            elif kind == "GPS_GLOBAL_ORIGIN" and origin is None:
                origin = (m.latitude * 1e-7, m.longitude * 1e-7)
            elif kind == "HOME_POSITION":
                home_alt = m.altitude * 1e-3
            elif kind == "COMMAND_ACK" and m.command in (mavutil.mavlink.MAV_CMD_NAV_TAKEOFF,
                                                         mavutil.mavlink.MAV_CMD_DO_REPOSITION):
                say(f"ack {m.command} result {m.result}")
            elif kind == "LOCAL_POSITION_NED":
                pos = (m.y, m.x, -m.z, math.hypot(m.vx, m.vy))
        if now - last_cmd < 1.0:
            continue
        last_cmd = now
        if origin is None or home_alt is None:
            for msg_id in (49, 242):            # GPS_GLOBAL_ORIGIN, HOME_POSITION
                c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
            continue
        if phase == "wait":
            if not armed:
                c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                continue
            c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, -1, 0, 0, math.nan,
                                    math.nan, math.nan, home_alt + gu)
            phase = "takeoff"
            say(f"take off to {gu:g} m above home ({home_alt + gu:.2f} m AMSL)")
        elif phase == "takeoff" and pos is not None and abs(pos[2] - gu) < 0.15 and pos[3] < 0.2 \
                and (mode >> 24) & 0xFF == 3:   # AUTO.LOITER: PX4 holds at the take-off height
            lat = origin[0] + gn / M_PER_DEG
            lon = origin[1] + ge / (M_PER_DEG * math.cos(math.radians(origin[0])))
            # COMMAND_INT in MAV_FRAME_GLOBAL_INT (the one frame PX4 takes): 1e-7 degree, where COMMAND_LONG's
            # float32 latitude would round to about 0.4 m
            c.mav.command_int_send(1, 1, mavutil.mavlink.MAV_FRAME_GLOBAL_INT, mavutil.mavlink.MAV_CMD_DO_REPOSITION,
                                   0, 0, -1, mavutil.mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan,
                                   round(lat * 1e7), round(lon * 1e7), home_alt + gu)
            phase = "going"
            say(f"reposition to {ge:g} {gn:g} {gu:g} -> engaged")
        elif phase == "going" and pos is not None and math.dist(pos[:3], (ge, gn, gu)) < ARRIVE_M \
                and pos[3] < SLOW_MPS:
            say("arrived at goal")
            phase = "arrived"
    say(f"done ({phase})")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:            # px4_flight.py stops it with SIGINT
        say("stopped")
