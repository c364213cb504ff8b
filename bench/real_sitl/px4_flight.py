"""One flight of `companion run` against PX4 SIH (real PX4, loopback only), judged from SIH's ground truth.

    .venv/bin/python bench/real_sitl/px4_flight.py --course slalom --out out/real_sitl/px4-slalom-1

Starts PX4 (/work/sitl/px4-run.sh, a fresh working dir), the obstacle feed
(/work/shared/tools/px4_obstacle_feed.py --truth --src-comp 158: the course's poles ray-cast from SIH's true
pose, sent to the service as a companion-side sensor; --poslog records PX4's estimate with its mode), a truth
logger (HIL_STATE_QUATERNION from PX4's SIH display link, 127.0.0.1:19450 -> 19410, in the estimator's frame
by GPS_GLOBAL_ORIGIN exactly as the feed converts it) and the service with its default config
(`companion run --url udpin:127.0.0.1:14540 --goal X Y Z --auto-engage`, cwd = the out dir, so its flight log
is OUT/out/flight.jsonl). Waits for the service's "arrived at goal" (then --hold-s more) or --limit-s, stops
everything, and writes OUT/result.json.

--mode goto flies the peer instead of the service: PX4's own Go-to (px4_goto.py: take off, one
MAV_CMD_DO_REPOSITION to the goal), judged the same way from the same truth.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

os.environ["MAVLINK20"] = "1"
import flightkit as fk
from courses import COURSES, Course
from pymavlink.dialects.v20 import ardupilotmega as M

PX4_RUN = "/work/sitl/px4-run.sh"
FEED = "/work/shared/tools/px4_obstacle_feed.py"
M_PER_DEG = math.radians(1.0) * 6371000.0        # the feed's sphere: the poles sit where its rays put them
SIH_LOCAL, SIH_REMOTE = 19450, 19410             # PX4's SIH display link (px4-rc.mavlink)
PORTS = [("udp", 14540), ("udp", 14550), ("udp", SIH_REMOTE), ("udp", 18570), ("udp", 14580)]


class TruthLog(threading.Thread):
    """HIL_STATE_QUATERNION (SIH's true pose) from PX4's SIH display link, raw lat/lon, stamped on wall time;
    asks for GPS_GLOBAL_ORIGIN (MAV_CMD_REQUEST_MESSAGE) and for the truth at 50 Hz on that link."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", SIH_REMOTE))
        self.sock.settimeout(0.1)
        self.rows: list[tuple[float, float, float, float]] = []     # wall, lat, lon, alt (m AMSL)
        self.origin: tuple[float, float] | None = None
        self.home_z: list[tuple[float, float]] = []                  # HOME_POSITION z (NED, local) as it changed
        self.stop = threading.Event()

    def run(self) -> None:
        me = M.MAVLink(None, srcSystem=255, srcComponent=191)
        rx = M.MAVLink(None)
        rx.robust_parsing = True
        next_req = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_req:
                next_req = now + (1.0 if self.origin is None else 5.0)
                to = ("127.0.0.1", SIH_LOCAL)
                self.sock.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 20000, 0, 0, 0, 0, 0).pack(me), to)
                self.sock.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 M.MAVLINK_MSG_ID_HOME_POSITION, 500000, 0, 0, 0, 0, 0).pack(me), to)
                if self.origin is None:
                    self.sock.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                     M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0).pack(me), to)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "HIL_STATE_QUATERNION":
                    self.rows.append((time.time(), m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3))
                elif m.get_type() == "HOME_POSITION" and (not self.home_z or abs(self.home_z[-1][1] - m.z) > 0.01):
                    self.home_z.append((round(time.time(), 2), round(m.z, 3)))
                elif m.get_type() == "GPS_GLOBAL_ORIGIN" and self.origin is None:
                    self.origin = (m.latitude * 1e-7, m.longitude * 1e-7)


def feed_cmd(course: Course, poslog: Path, duration_s: float) -> list[str]:
    cmd = [str(fk.VENV_BIN / "python"), FEED, "--truth", "--src-comp", "158", "--poslog", str(poslog),
           "--goal", *(f"{g:g}" for g in course.goal), "--duration", f"{duration_s:g}"]
    for p in course.poles:
        cmd += ["--cyl", f"{p.x:g}", f"{p.y:g}", f"{p.r:g}"]
    return cmd


def read_poslog(path: Path, up: list[tuple[float, float]] | None = None,
                boot: list[tuple[float, float]] | None = None) -> tuple[fk.Track, list[tuple[float, str, int]]]:
    """The feed's CSV: PX4's estimate (ENU) on wall time, and the mode/armed changes (its height into `up`)."""
    track: fk.Track = []
    modes: list[tuple[float, str, int]] = []
    if not path.exists():
        return track, modes
    with open(path) as f:
        for row in csv.DictReader(f):
            t = float(row["wall"])
            track.append((t, float(row["y_e"]), float(row["x_n"])))
            if up is not None:
                up.append((t, -float(row["z_d"])))
            if boot is not None:
                boot.append((t, float(row["boot_ms"]) * 1e-3))
            key = (row["mode"], int(row["armed"]))
            if not modes or modes[-1][1:] != key:
                modes.append((t, *key))
    return track, modes


def fly(course: Course, out: Path, limit_s: float, hold_s: float, mode: str = "companion") -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    busy = [f"{p}/{n}" for p, n in PORTS if fk.port_busy(p, n)]
    if busy:
        raise SystemExit(f"ports in use, another PX4/feed/service is running: {busy}")
    load_start = fk.host_load()
    procs = fk.Procs()
    truth = TruthLog()
    truth.start()
    px4_dir = out / "px4"
    env = dict(os.environ, PX4_RUN_DIR=str(px4_dir))
    t_launch = time.time()
    pid = int(subprocess.run([PX4_RUN], env=env, capture_output=True, text=True, check=True).stdout.strip())
    commands: dict[str, Any] = {"px4": f"PX4_RUN_DIR={px4_dir} {PX4_RUN}"}
    svc = None
    watch = fk.ServiceWatch(out / "service.log")
    try:
        feed = feed_cmd(course, out / "poslog.csv", limit_s + 90)
        commands["feed"] = " ".join(feed)
        procs.start("feed", feed, out, out / "feed.log")
        cmd = (fk.service_cmd("udpin:127.0.0.1:14540", course.goal) if mode == "companion" else
               [str(fk.VENV_BIN / "python"), str(Path(__file__).resolve().parent / "px4_goto.py"),
                "--goal", *(f"{g:g}" for g in course.goal)])
        commands["service"] = f"cd {out} && " + " ".join(cmd)
        svc = procs.start("service", cmd, out, None)
        assert svc.stdout is not None
        watch.follow(svc.stdout)
        deadline = time.time() + limit_s
        while time.time() < deadline and svc.poll() is None and not watch.arrived.wait(0.5):
            pass
        if watch.arrived.is_set():
            time.sleep(hold_s)
        t_end = time.time()
    finally:
        rcs = procs.stop_all()
        subprocess.run([PX4_RUN, "stop", str(pid)], check=False)
        truth.stop.set()
        truth.join(2)
        truth.sock.close()
    feed_log = (out / "feed.log").read_text(errors="replace")
    origin = truth.origin
    mo = re.search(r"EKF origin lat=(-?\d+) lon=(-?\d+)", feed_log)
    feed_origin = (int(mo.group(1)) * 1e-7, int(mo.group(2)) * 1e-7) if mo else None
    origin = origin or feed_origin
    true_track: fk.Track = []
    if origin is not None:
        with open(out / "truth.csv", "w") as f:
            f.write("wall,lat,lon,alt_m,east,north\n")
            for t, lat, lon, alt in truth.rows:
                e, n = fk.latlon_to_en(lat, lon, origin, M_PER_DEG)
                true_track.append((t, e, n))
                f.write(f"{t:.4f},{lat:.7f},{lon:.7f},{alt:.3f},{e:.4f},{n:.4f}\n")
    est_up: list[tuple[float, float]] = []
    boot: list[tuple[float, float]] = []
    est, modes = read_poslog(out / "poslog.csv", est_up, boot)
    t_offboard = next((t for t, m, a in modes if m == "OFFBOARD"), None)
    t_start = t_offboard or watch.engaged_t
    ground = [alt for t, _, _, alt in truth.rows if t <= t_launch + 3.0] or [r[3] for r in truth.rows[:1]]
    flown = [(t, alt - ground[0]) for t, _, _, alt in truth.rows] if ground else []
    texts = [ln.split(" ", 2)[2] for ln in feed_log.splitlines() if "STATUSTEXT" in ln]
    # the simulator itself failing (SIH's baro/mag/battery going silent: PX4's low-priority work queue stalled),
    # not the service: run_all.py reruns such a flight
    faults = sorted({t.split(": ", 1)[-1].strip() for t in texts
                     if "No valid data from" in t or "Battery unhealthy" in t})
    res: dict[str, Any] = {
        "autopilot": "px4", "mode": mode,
        "sitl_fault": faults or None, "course": course.name, "goal": course.goal,
        "poles": [[p.x, p.y, p.r] for p in course.poles], "out": str(out), "commands": commands,
        "reached": watch.arrived_t is not None,
        # from OFFBOARD (the service) or the Go-to sent (PX4's own)
        "t_offboard_to_arrival_s": round(watch.arrived_t - t_start, 2) if watch.arrived_t and t_start else None,
        "t_launch_to_offboard_s": round(t_offboard - t_launch, 2) if t_offboard else None,
        "truth_origin": origin, "feed_origin": feed_origin,
        "modes": [[round(t - t_launch, 2), m, a] for t, m, a in modes],
        "metrics": fk.metrics(course, true_track, t_start, watch.arrived_t, t_end),
        "goal_approach": fk.goal_approach(out / "out" / "flight.jsonl", watch),
        "home_position_local_z": truth.home_z,
        "true_height_m": fk.height_stats(flown, t_start, t_end),     # SIH's truth less its start, OFFBOARD..end
        "est_height_local_m": fk.height_stats(est_up, t_start, t_end),  # PX4's local up: the service's goal z frame
        "host": {"start": load_start, "end": fk.host_load()},
        "realtime": fk.realtime_factor(boot, t_start, t_end),
        "estimator": fk.estimator_error(true_track, est),
        "lateral": fk.lateral_split(true_track, est, course.goal, t_start, watch.arrived_t) if not course.poles
        else {},
        "service": watch.notable(), "flight_log": fk.flight_log_summary(out / "out" / "flight.jsonl"),
        "px4_statustext": [ln.split(" ", 2)[2] for ln in feed_log.splitlines() if "STATUSTEXT" in ln][:60],
        "returncodes": rcs, "git": fk.git_state(),
    }
    fk.write_json(out / "result.json", res)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--course", choices=sorted(COURSES), default="slalom")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--limit-s", type=float, default=240.0, help="from the service's start to giving up")
    ap.add_argument("--hold-s", type=float, default=10.0, help="kept flying after the arrival (to see it stay)")
    ap.add_argument("--mode", choices=("companion", "goto"), default="companion",
                    help="goto: PX4's own Go-to to the goal, no service (the free course's peer)")
    a = ap.parse_args()
    r = fly(COURSES[a.course], a.out.resolve(), a.limit_s, a.hold_s, a.mode)
    m = r["metrics"]
    print(f"px4 {a.course}: reached={r['reached']} t={r['t_offboard_to_arrival_s']} contacts={m.get('contacts')} "
          f"min_hull_clearance={m.get('min_hull_clearance_m')} circled={r['goal_approach']['circled']}")


if __name__ == "__main__":
    main()
