"""One flight against ArduCopter SITL (real ArduPilot, loopback only), judged from SITL's true position.

    .venv/bin/python bench/real_sitl/ardupilot_flight.py --course slalom --mode companion --out out/real_sitl/ap-1

Starts ArduCopter (/work/sitl/ardupilot-run.sh OUT/extra.parm: PRX1_TYPE 2 MAVLink proximity, SERIAL1/2 MAVLink2,
AVOID_ENABLE 0 unless BendyRuler flies), then in this process:
- a GCS link on SERIAL0 (tcp 5760, 255/190; SITL runs once it is there): SIMSTATE (id 164, SITL's true
  lat/lng/attitude) and LOCAL_POSITION_NED at 50 Hz, GPS_GLOBAL_ORIGIN, HOME_POSITION, the modes, STATUSTEXT,
  and the DISTANCE_SENSOR sectors ArduPilot's proximity library sends;
- the lidar on SERIAL2 (tcp 5763): OBSTACLE_DISTANCE (72 x 5 deg, body frame, 0.2-20 m) at 15 Hz, ray-cast
  from the true position (SIMSTATE, east/north of the EKF origin with ArduPilot's own flat-earth scale) and
  true yaw. --mode companion sends it as 1/158 (a component the service reads range data from: ArduPilot
  routes the broadcast to the service's SERIAL1); --mode sectors as 1/159 (the service ignores it and hears
  only ArduPilot's 8 DISTANCE_SENSOR sectors);
- companion and sectors: the service with its default config (`companion run --url tcp:127.0.0.1:5762 --goal X Y Z
  --auto-engage`, cwd = OUT, flight log OUT/out/flight.jsonl);
- bendyruler: no service; a pilot on the GCS link arms in GUIDED (retried until the EKF is ready), takes off to
  the goal height, and sends one SET_POSITION_TARGET_LOCAL_NED to the goal (OA_TYPE 1, AVOID_ENABLE 3,
  OA_MARGIN_MAX --margin, GUID_OPTIONS 64); arrived within 0.3 m and below 0.3 m/s.
Writes OUT/result.json.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ["MAVLINK20"] = "1"

import flightkit as fk
from courses import COURSES, Course
from pymavlink import mavutil

AP_RUN = "/work/sitl/ardupilot-run.sh"
M_PER_DEG = 0.011131884502145034 * 1e7          # ArduPilot's LATLON_TO_M (per 1e-7 degree)
PORTS = [("tcp", 5760), ("tcp", 5762), ("tcp", 5763), ("udp", 5501)]
MODES = ("companion", "sectors", "bendyruler")
ML = mavutil.mavlink


def parm_text(mode: str, margin: float) -> str:
    lines = ["SERIAL1_PROTOCOL 2", "SERIAL2_PROTOCOL 2", "PRX1_TYPE 2"]
    if mode == "bendyruler":
        lines += ["AVOID_ENABLE 3", "OA_TYPE 1", f"OA_MARGIN_MAX {margin:g}", "GUID_OPTIONS 64"]
    else:
        lines += ["AVOID_ENABLE 0", "OA_TYPE 0"]
    return "\n".join(lines) + "\n"


def connect(url: str, sysid: int, compid: int, timeout_s: float = 30.0) -> Any:
    end = time.time() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, autoreconnect=False)
        except OSError:
            if time.time() > end:
                raise
            time.sleep(0.5)


class Vehicle:
    """What the GCS link hears, shared with the lidar and the pilot (one lock)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.origin: tuple[float, float] | None = None        # GPS_GLOBAL_ORIGIN (deg)
        self.first_fix: tuple[float, float] | None = None     # the first SIMSTATE, until the origin is known
        self.pose: tuple[float, float, float] | None = None   # true east, north (m), yaw (rad)
        self.truth_raw: list[tuple[float, float, float]] = []  # wall, lat, lng (deg)
        self.est: fk.Track = []
        self.est_z: list[tuple[float, float]] = []             # wall, LOCAL_POSITION_NED up (m)
        self.boot: list[tuple[float, float]] = []              # wall, LOCAL_POSITION_NED time_boot_ms (s)
        self.est_u = 0.0
        self.est_speed = 0.0
        self.home: dict[str, float] | None = None
        self.modes: list[tuple[float, str, bool]] = []
        self.texts: list[tuple[float, str]] = []
        self.sectors: Counter[int] = Counter()
        self.sector_hits: Counter[int] = Counter()             # sectors with a return (< max_distance)
        self.sector_min_m = math.inf
        self.scans = 0

    @property
    def mode(self) -> str:
        return self.modes[-1][1] if self.modes else ""

    @property
    def armed(self) -> bool:
        return self.modes[-1][2] if self.modes else False


class Pilot:
    """BendyRuler's pilot: GUIDED, arm (retried), take off to the goal height, one position target to the goal."""

    def __init__(self, goal: tuple[float, float, float]) -> None:
        self.goal = goal
        self.phase = "arm"
        self.last = 0.0
        self.target_t: float | None = None
        self.arrived_t: float | None = None
        self.sent = 0

    def step(self, c: Any, v: Vehicle, now: float) -> None:
        home_u = -v.home["z"] if v.home else 0.0
        due = now - self.last >= 2.0
        if self.phase == "arm":
            if v.armed:
                self.phase, self.last = "takeoff", 0.0
            elif due and v.origin is not None:
                c.mav.set_mode_send(1, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
                c.mav.command_long_send(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                self.last = now
        elif self.phase == "takeoff":
            if v.est_u - home_u > self.goal[2] - 0.2:
                self.phase, self.last = "target", 0.0
            elif due:
                c.mav.command_long_send(1, 1, ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, self.goal[2])
                self.last = now
        elif self.phase == "target":
            if self.sent < 3 and now - self.last >= 0.3:
                gx, gy, gz = self.goal
                c.mav.set_position_target_local_ned_send(0, 1, 1, ML.MAV_FRAME_LOCAL_NED, 0x0DF8, gy, gx,
                                                         -(home_u + gz), 0, 0, 0, 0, 0, 0, 0, 0)
                self.sent, self.last = self.sent + 1, now
                self.target_t = self.target_t or time.time()
            if v.est and self.arrived_t is None:
                _, e, n = v.est[-1]
                d = math.dist((e, n, v.est_u - home_u), self.goal)
                if d < fk.ARRIVE_M and v.est_speed < 0.3:
                    self.arrived_t = time.time()


def gcs_loop(v: Vehicle, stop: threading.Event, pilot: Pilot | None) -> None:
    c = connect("tcp:127.0.0.1:5760", 255, 190)
    next_hb = next_req = 0.0
    while not stop.is_set():
        now = time.monotonic()
        if now >= next_hb:
            c.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        if now >= next_req:
            next_req = now + (1.0 if v.origin is None or v.home is None else 5.0)
            for msg_id, us in ((ML.MAVLINK_MSG_ID_SIMSTATE, 20000), (ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000),
                               (ML.MAVLINK_MSG_ID_DISTANCE_SENSOR, 50000), (ML.MAVLINK_MSG_ID_HOME_POSITION, 1000000)):
                c.mav.command_long_send(1, 1, ML.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0)
            if v.origin is None:
                c.mav.command_long_send(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                                        0, 0, 0, 0, 0, 0)
        m = c.recv_match(blocking=True, timeout=0.02)
        while m is not None:
            on_message(v, m)
            m = c.recv_match(blocking=False)
        if pilot is not None:
            with v.lock:
                pilot.step(c, v, time.time())
    c.close()


def on_message(v: Vehicle, m: Any) -> None:
    ty, t = m.get_type(), time.time()
    if m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
        return
    with v.lock:
        if ty == "SIMSTATE":
            lat, lng = m.lat * 1e-7, m.lng * 1e-7
            v.truth_raw.append((t, lat, lng))
            v.first_fix = v.first_fix or (lat, lng)
            e, n = fk.latlon_to_en(lat, lng, v.origin or v.first_fix, M_PER_DEG)
            v.pose = (e, n, m.yaw)
        elif ty == "LOCAL_POSITION_NED":
            v.est.append((t, m.y, m.x))
            v.est_z.append((t, -m.z))
            v.boot.append((t, m.time_boot_ms * 1e-3))
            v.est_u, v.est_speed = -m.z, math.sqrt(m.vx ** 2 + m.vy ** 2 + m.vz ** 2)
        elif ty == "GPS_GLOBAL_ORIGIN" and v.origin is None:
            v.origin = (m.latitude * 1e-7, m.longitude * 1e-7)
        elif ty == "HOME_POSITION":
            v.home = {"lat": m.latitude * 1e-7, "lon": m.longitude * 1e-7, "x": m.x, "y": m.y, "z": m.z}
        elif ty == "HEARTBEAT":
            mode, armed = mavutil.mode_string_v10(m), bool(m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
            if not v.modes or v.modes[-1][1:] != (mode, armed):
                v.modes.append((t, mode, armed))
        elif ty == "STATUSTEXT":
            v.texts.append((t, m.text))
        elif ty == "DISTANCE_SENSOR":
            v.sectors[m.orientation] += 1
            if m.current_distance < m.max_distance:
                v.sector_hits[m.orientation] += 1
                v.sector_min_m = min(v.sector_min_m, m.current_distance / 100)


def lidar_loop(v: Vehicle, course: Course, comp: int, stop: threading.Event, hz: float = 15.0) -> None:
    c = connect("tcp:127.0.0.1:5763", 1, comp)
    nxt = 0.0
    while not stop.is_set():
        while c.recv_match(blocking=False) is not None:      # drain what ArduPilot streams on SERIAL2
            pass
        now = time.monotonic()
        with v.lock:
            pose = v.pose
        if pose is not None and now >= nxt:
            nxt = now + 1.0 / hz
            dist = fk.ray_cast(pose[0], pose[1], pose[2], course.poles)
            c.mav.obstacle_distance_send(int(now * 1e6), ML.MAV_DISTANCE_SENSOR_LASER, dist, fk.BIN_DEG, fk.MIN_CM,
                                         fk.MAX_CM, float(fk.BIN_DEG), 0.0, ML.MAV_FRAME_BODY_FRD)
            v.scans += 1
        time.sleep(0.005)
    c.close()


def fly(course: Course, mode: str, out: Path, limit_s: float, hold_s: float, margin: float) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    busy = [f"{p}/{n}" for p, n in PORTS if fk.port_busy(p, n)]
    if busy:
        raise SystemExit(f"ports in use, another ArduPilot SITL is running: {busy}")
    parm = out / "extra.parm"
    parm.write_text(parm_text(mode, margin))
    ap_dir = out / "ap"
    t_launch = time.time()
    pid = int(subprocess.run([AP_RUN, str(parm)], env=dict(os.environ, AP_RUN_DIR=str(ap_dir)), capture_output=True,
                             text=True, check=True).stdout.strip())
    commands: dict[str, Any] = {"ardupilot": f"AP_RUN_DIR={ap_dir} {AP_RUN} {parm}", "parm": parm.read_text()}
    load_start = fk.host_load()
    v, stop, procs = Vehicle(), threading.Event(), fk.Procs()
    pilot = Pilot(course.goal) if mode == "bendyruler" else None
    watch = fk.ServiceWatch(out / "service.log")
    threads = [threading.Thread(target=gcs_loop, args=(v, stop, pilot), daemon=True),
               threading.Thread(target=lidar_loop, args=(v, course, 158 if mode == "companion" else 159, stop),
                                daemon=True)]
    try:
        threads[0].start()
        time.sleep(1.0)
        threads[1].start()
        deadline = time.time() + limit_s
        if pilot is None:
            cmd = fk.service_cmd("tcp:127.0.0.1:5762", course.goal)
            commands["service"] = f"cd {out} && " + " ".join(cmd)
            svc = procs.start("service", cmd, out, None)
            assert svc.stdout is not None
            watch.follow(svc.stdout)
            while time.time() < deadline and svc.poll() is None and not watch.arrived.wait(0.5):
                pass
            arrived_t = watch.arrived_t
        else:
            while time.time() < deadline and pilot.arrived_t is None and all(th.is_alive() for th in threads):
                time.sleep(0.5)
            arrived_t = pilot.arrived_t
        if arrived_t is not None:
            time.sleep(hold_s)
        t_end = time.time()
    finally:
        rcs = procs.stop_all()
        stop.set()
        for th in threads:
            th.join(3)
        subprocess.run([AP_RUN, "stop", str(pid)], check=False)
    origin = v.origin or v.first_fix
    truth: fk.Track = []
    if origin is not None:
        with open(out / "truth.csv", "w") as f:
            f.write("wall,lat,lng,east,north\n")
            for t, lat, lng in v.truth_raw:
                e, n = fk.latlon_to_en(lat, lng, origin, M_PER_DEG)
                truth.append((t, e, n))
                f.write(f"{t:.4f},{lat:.7f},{lng:.7f},{e:.4f},{n:.4f}\n")
    with open(out / "est.csv", "w") as f:
        f.write("wall,east,north\n")
        f.writelines(f"{t:.4f},{e:.4f},{n:.4f}\n" for t, e, n in v.est)
    t_guided = next((t for t, m, a in v.modes if m == "GUIDED" and a), None)
    t_start = pilot.target_t if pilot is not None else watch.engaged_t
    fix_off = fk.latlon_to_en(*v.first_fix, v.origin, M_PER_DEG) if v.first_fix and v.origin else None
    home_u = -v.home["z"] if v.home else 0.0
    est3 = [(t, e, n, u - home_u) for (t, e, n), (_, u) in zip(v.est, v.est_z, strict=True)]
    res: dict[str, Any] = {
        "autopilot": "ardupilot", "mode": mode if mode != "bendyruler" else f"bendyruler-m{margin:g}",
        "course": course.name, "goal": course.goal, "poles": [[p.x, p.y, p.r] for p in course.poles],
        "out": str(out), "commands": commands, "reached": arrived_t is not None,
        "t_start_to_arrival_s": round(arrived_t - t_start, 2) if arrived_t and t_start else None,
        "t_start_is": "position target sent" if pilot else "service engaged (after its GUIDED takeoff)",
        "t_launch_to_start_s": round(t_start - t_launch, 2) if t_start else None,
        "t_launch_to_armed_guided_s": round(t_guided - t_launch, 2) if t_guided else None,
        "origin": v.origin, "home": v.home, "first_truth_fix_from_origin_m": fix_off,
        "modes": [[round(t - t_launch, 2), m, a] for t, m, a in v.modes],
        "metrics": fk.metrics(course, truth, t_start, arrived_t, t_end),
        "estimator": fk.estimator_error(truth, v.est),
        "lateral": fk.lateral_split(truth, v.est, course.goal, t_start, arrived_t) if not course.poles else {},
        "est_height_above_home_m": fk.height_stats([(t, u) for t, _, _, u in est3], t_start, t_end),
        "host": {"start": load_start, "end": fk.host_load()},
        "realtime": fk.realtime_factor(v.boot, t_start, t_end),
        "lidar_scans_sent": v.scans,
        "ardupilot_sectors": {"per_orientation": dict(v.sectors), "with_return": dict(v.sector_hits),
                              "min_m": v.sector_min_m if math.isfinite(v.sector_min_m) else None},
        "statustext": [f"{t - t_launch:.1f} {s}" for t, s in v.texts][:80], "returncodes": rcs, "git": fk.git_state(),
    }
    if pilot is None:
        res["goal_approach"] = fk.goal_approach(out / "out" / "flight.jsonl", watch)
        res["service"] = watch.notable()
        res["flight_log"] = fk.flight_log_summary(out / "out" / "flight.jsonl")
    else:
        res["goal_approach"] = fk.track_goal_approach(est3, course.goal, t_start, arrived_t, t_end)
    fk.write_json(out / "result.json", res)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--course", choices=sorted(COURSES), default="slalom")
    ap.add_argument("--mode", choices=MODES, default="companion")
    ap.add_argument("--margin", type=float, default=2.0, help="bendyruler: OA_MARGIN_MAX (ArduPilot ships 5)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--limit-s", type=float, default=300.0, help="from ArduPilot's start (the EKF takes ~40 s)")
    ap.add_argument("--hold-s", type=float, default=10.0, help="kept flying after the arrival (to see it stay)")
    a = ap.parse_args()
    r = fly(COURSES[a.course], a.mode, a.out.resolve(), a.limit_s, a.hold_s, a.margin)
    m = r["metrics"]
    print(f"ardupilot {r['mode']} {a.course}: reached={r['reached']} t={r['t_start_to_arrival_s']} "
          f"contacts={m.get('contacts')} min_hull_clearance={m.get('min_hull_clearance_m')}")


if __name__ == "__main__":
    main()
