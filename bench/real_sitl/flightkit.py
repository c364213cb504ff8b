"""What both autopilots' flights share: the ray cast, lat/lon to ENU, the processes, the service's output
and flight log, and the metrics from the true track."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from courses import Course, Pole

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = ROOT / ".venv" / "bin"
HULL_M = 0.2                       # the vehicle's hull radius: contact when centre-to-surface < HULL_M
ARRIVE_M = 0.3                     # the service's goal_tolerance_m default
LEAVE_M = 0.5                      # "left again": beyond ARRIVE_M + 0.2 m hysteresis after an entry
N_BINS, BIN_DEG, MIN_CM, MAX_CM = 72, 5, 20, 2000


def ray_cast(east: float, north: float, yaw_rad: float, poles: tuple[Pole, ...]) -> list[int]:
    """OBSTACLE_DISTANCE distances (cm), bin i at yaw + 5 i degrees clockwise (body FRD, as the sensor is
    mounted); no return within MAX_CM is MAX_CM + 1 (MAVLink's "nothing seen")."""
    out = []
    for i in range(N_BINS):
        az = yaw_rad + math.radians(BIN_DEG * i)
        de, dn = math.sin(az), math.cos(az)
        best = math.inf
        for p in poles:
            fx, fy = east - p.x, north - p.y
            b = fx * de + fy * dn
            disc = b * b - (fx * fx + fy * fy - p.r * p.r)
            if disc >= 0:
                t = -b - math.sqrt(disc)
                if 0 < t < best:
                    best = t
        cm = best * 100
        out.append(max(MIN_CM, int(cm)) if cm <= MAX_CM else MAX_CM + 1)
    return out


def latlon_to_en(lat_deg: float, lon_deg: float, origin: tuple[float, float], m_per_deg: float) -> tuple[float, float]:
    """Flat-earth east, north (m) of origin (lat, lon degrees): the autopilot's own local-frame approximation."""
    north = (lat_deg - origin[0]) * m_per_deg
    east = (lon_deg - origin[1]) * m_per_deg * math.cos(math.radians(origin[0]))
    return east, north


def port_busy(proto: str, port: int) -> bool:
    """Whether something on this machine already listens on (or is bound to) proto/port."""
    flag = "-lnt" if proto == "tcp" else "-lnu"
    out = subprocess.run(["ss", flag, "-H"], capture_output=True, text=True).stdout
    return any(line.split()[3].endswith(f":{port}") for line in out.splitlines() if len(line.split()) > 3)


class Procs:
    """The processes a flight starts (each in its own session), stopped in reverse order."""

    def __init__(self) -> None:
        self.items: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, name: str, cmd: list[str], cwd: Path, log: Path | None) -> subprocess.Popen[bytes]:
        """cmd in its own session, stdout and stderr to log (None: a pipe)."""
        with open(log, "wb") if log else open(os.devnull, "wb") as f:
            p = subprocess.Popen(cmd, cwd=cwd, stdout=f if log else subprocess.PIPE, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
        self.items.append((name, p))
        return p

    def stop(self, p: subprocess.Popen[bytes], sig: int = signal.SIGINT, wait_s: float = 10.0) -> int | None:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(wait_s)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        return p.returncode

    def stop_all(self) -> dict[str, int | None]:
        return {name: self.stop(p) for name, p in reversed(self.items)}


@dataclass
class ServiceWatch:
    """`companion run`'s output, each line stamped with the wall time it came, and what it said."""

    path: Path
    lines: list[tuple[float, str]] = field(default_factory=list)
    arrived_t: float | None = None
    engaged_t: float | None = None
    arrived: threading.Event = field(default_factory=threading.Event)

    def follow(self, stream: IO[bytes]) -> threading.Thread:
        def run() -> None:
            with open(self.path, "w", buffering=1) as f:
                for raw in stream:
                    t, line = time.time(), raw.decode(errors="replace").rstrip()
                    self.lines.append((t, line))
                    f.write(f"{t:.3f} {line}\n")
                    if "arrived at goal" in line and self.arrived_t is None:
                        self.arrived_t = t
                        self.arrived.set()
                    if "-> engaged" in line and self.engaged_t is None:
                        self.engaged_t = t
        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th

    def notable(self) -> dict[str, Any]:
        """Failsafes, warnings, the braking model lines, engagement phases and anything about the goal."""
        keys = ("braking model", "failsafe", "WARNING", "ERROR", "engage ", "arrived", "pushed", "refus",
                "Traceback", "climb stopped", "range source")
        return {"lines": [f"{t:.3f} {s}" for t, s in self.lines if any(k in s for k in keys)][:200],
                "warnings": sum(" WARNING " in s for _, s in self.lines),
                "errors": sum(" ERROR " in s or "Traceback" in s for _, s in self.lines)}


def service_cmd(url: str, goal: tuple[float, float, float]) -> list[str]:
    """The service with its default config (no --config): its flight log goes to out/flight.jsonl of its cwd.
    With COMPANION_SRC set (a folder holding a `companion/` package, e.g. `git archive` of one commit, as
    run_all.py --pin-service makes it), that copy runs instead of the editable install (the cwd, the out dir,
    holds no `companion/`, so PYTHONPATH comes first)."""
    args = ["run", "--url", url, "--goal", *(f"{g:g}" for g in goal), "--auto-engage"]
    src = os.environ.get("COMPANION_SRC")
    if src:
        return ["env", f"PYTHONPATH={src}", str(VENV_BIN / "python"), "-m", "companion", *args]
    return [str(VENV_BIN / "companion"), *args]


def flight_log_summary(path: Path) -> dict[str, Any]:
    """The JSONL flight log: planned ticks, the guard's cuts, what was sent, and why ticks held."""
    planned = cuts = 0
    held: Counter[str] = Counter()
    modes: Counter[str] = Counter()
    braking: Counter[str] = Counter()
    rooms: list[float] = []
    max_obs = 0
    first_cut: float | None = None
    if not path.exists():
        return {"missing": str(path)}
    with open(path) as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "planner" in rec:
                planned += 1
                g = rec.get("guard") or {}
                if g.get("cut"):
                    cuts += 1
                    if first_cut is None:
                        first_cut = rec.get("t_s")
                if g.get("room_m") is not None:
                    rooms.append(float(g["room_m"]))
                if g.get("braking"):
                    braking[json.dumps([round(float(v), 3) for v in g["braking"]])] += 1
                sent = rec.get("sent") or {}
                modes[f"{sent.get('mode')}/{sent.get('mask')}"] += 1
                max_obs = max(max_obs, len(rec.get("obstacles", {}).get("radius_m", [])))
            elif "reason" in rec:
                held[str(rec["reason"])] += 1
    return {"planned_ticks": planned, "guard_cuts": cuts,
            "guard_cut_share": round(cuts / planned, 4) if planned else None,
            "first_cut_t_s": first_cut, "min_room_m": round(min(rooms), 3) if rooms else None,
            "braking_models": dict(braking), "sent": dict(modes), "held": dict(held), "max_obstacles": max_obs}


Track = list[tuple[float, float, float]]          # (wall time, east, north)


def metrics(course: Course, truth: Track, t_start: float | None, t_arrived: float | None,
            t_end: float) -> dict[str, Any]:
    """From the true track between t_start (OFFBOARD/GUIDED) and t_end: contacts (episodes with
    centre-to-surface < HULL_M, per pole), the minimum hull clearance, the free course's lateral deviation
    from the line home->goal (up to the arrival)."""
    gx, gy, _ = course.goal
    fly = [s for s in truth if t_start is not None and t_start <= s[0] <= t_end]
    out: dict[str, Any] = {"truth_samples": len(fly), **truth_times(truth, course.goal, t_start)}
    if course.poles and fly:
        contacts, in_contact, worst, worst_at = 0, False, math.inf, None
        per_pole: Counter[int] = Counter()
        for t, e, n in fly:
            d = [(math.hypot(e - p.x, n - p.y) - p.r, i) for i, p in enumerate(course.poles)]
            s, i = min(d)
            if s < worst:
                worst, worst_at = s, (round(t - (t_start or 0), 2), round(e, 3), round(n, 3), i)
            if s < HULL_M and not in_contact:
                contacts += 1
                per_pole[i] += 1
            in_contact = s < HULL_M
        out.update(contacts=contacts, contact_poles=dict(per_pole), min_hull_clearance_m=round(worst - HULL_M, 3),
                   closest={"t_s": worst_at[0], "east": worst_at[1], "north": worst_at[2], "pole": worst_at[3]}
                   if worst_at else None)
    if fly:
        seg = [s for s in fly if t_arrived is None or s[0] <= t_arrived]
        length = math.hypot(gx, gy)
        lat = [abs(e * gy - n * gx) / length for _, e, n in seg]
        if not course.poles:
            out.update(max_lateral_dev_m=round(max(lat), 3),
                       rms_lateral_dev_m=round(math.sqrt(sum(v * v for v in lat) / len(lat)), 3))
        out["path_length_m"] = round(sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in itertools.pairwise(fly)), 2)
        te, tn = fly[-1][1], fly[-1][2]
        out["final_truth_to_goal_m"] = round(math.hypot(te - gx, tn - gy), 3)
        if t_arrived is not None and seg:
            out["truth_to_goal_at_arrival_m"] = round(math.hypot(seg[-1][1] - gx, seg[-1][2] - gy), 3)
    return out


def goal_approach(path: Path, service: ServiceWatch) -> dict[str, Any]:
    """From the flight log (the service's own frame and goal, 3-D, as it judges arrival): how often the vehicle
    came within ARRIVE_M of the goal, whether it left again beyond LEAVE_M before the first arrival, and how
    often the service said it arrived or was pushed off. circled: any of those, or near but never arrived."""
    goal: list[float] | None = None
    inside = left = arrived = False
    entries, near_t, goals = 0, None, set()
    if path.exists():
        with open(path) as f:
            for line in f:
                rec = json.loads(line)
                goal = rec.get("goal_m", goal)
                if goal is None or "state" not in rec:
                    continue
                goals.add(round(goal[2], 2))
                arrived = arrived or rec.get("reason") == "arrived" or bool((rec.get("setpoint") or {}).get("arrived"))
                d = math.dist(rec["state"]["pos_m"], goal)
                if d < ARRIVE_M and not inside:
                    inside, entries, near_t = True, entries + 1, near_t or rec["t_s"]
                elif d > LEAVE_M and inside:
                    inside, left = False, left or not arrived
    arrivals = sum("arrived at goal" in s for _, s in service.lines)
    pushed = sum("pushed" in s and "from the goal" in s for _, s in service.lines)
    return {"entries_within_0_3": entries, "left_before_arrival": left, "arrivals_said": arrivals,
            "pushed_off_said": pushed, "goal_z_values": len(goals), "goal_z_range_m":
            [min(goals), max(goals)] if goals else None,
            "circled": left or arrivals > 1 or pushed > 0 or (near_t is not None and arrivals == 0)}


def estimator_error(truth: Track, est: Track) -> dict[str, Any]:
    """Horizontal distance between the estimate and the truth nearest in time (both on wall time)."""
    if not truth or not est:
        return {}
    errs, j = [], 0
    for t, e, n in est[::10]:
        while j + 1 < len(truth) and truth[j + 1][0] <= t:
            j += 1
        errs.append(math.hypot(truth[j][1] - e, truth[j][2] - n))
    return {"est_err_max_m": round(max(errs), 3), "est_err_mean_m": round(sum(errs) / len(errs), 3)}


def lateral_split(truth: Track, est: Track, goal: tuple[float, float, float], t_start: float | None,
                  t_arrived: float | None) -> dict[str, Any]:
    """The free course's sideways error, split by who can see it, from t_start to the arrival: the estimate
    from its own line (its position at t_start to the goal: what the service steers, on what it knows), the
    truth from its own line (its position at t_start to the goal), and the estimator's own error across the
    course (truth less estimate, perpendicular to the line home->goal), which no one flying the estimate sees."""
    seg = [s for s in est if t_start is not None and s[0] >= t_start and (t_arrived is None or s[0] <= t_arrived)]
    if not seg or not truth:
        return {}
    gx, gy = goal[0], goal[1]

    def off_line(p: tuple[float, float], a: tuple[float, float]) -> float:
        dx, dy = gx - a[0], gy - a[1]
        return abs((p[0] - a[0]) * dy - (p[1] - a[1]) * dx) / max(math.hypot(dx, dy), 1e-9)

    ux, uy = gx / math.hypot(gx, gy), gy / math.hypot(gx, gy)
    est_dev, true_dev, cross, j, t0 = [], [], [], 0, None
    for t, e, n in seg:
        while j + 1 < len(truth) and truth[j + 1][0] <= t:
            j += 1
        te, tn = truth[j][1], truth[j][2]
        t0 = t0 or ((e, n), (te, tn))
        est_dev.append(off_line((e, n), t0[0]))
        true_dev.append(off_line((te, tn), t0[1]))
        cross.append(abs((te - e) * uy - (tn - n) * ux))
    return {"est_lateral_dev_m": round(max(est_dev), 3), "truth_lateral_from_start_m": round(max(true_dev), 3),
            "est_cross_err_max_m": round(max(cross), 3),
            "est_cross_err_rms_m": round(math.sqrt(sum(c * c for c in cross) / len(cross)), 3)}


def host_load() -> dict[str, Any]:
    """The machine's load (real-time SITLs on 2 cores): /proc/loadavg and the busiest processes right now."""
    try:
        load = [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        load = []
    ps = subprocess.run(["ps", "-eo", "pcpu=,pid=,args=", "--sort=-pcpu"], capture_output=True, text=True).stdout
    return {"t": round(time.time(), 2), "loadavg": load, "nproc": os.cpu_count(),
            "top": [" ".join(ln.split()[:5])[:140] for ln in ps.splitlines()[:4]]}


def truth_times(truth: Track, goal: tuple[float, float, float], t_from: float | None = None,
                start_m: float = 0.2) -> dict[str, Any]:
    """One definition for every mode, from the true track: the time from leaving the start (the first true
    horizontal displacement beyond start_m from where the vehicle was at t_from: OFFBOARD / the engagement / the
    BendyRuler target; None: the first sample) to the first true horizontal distance to the goal within
    ARRIVE_M; None when the truth never came that close. (PX4 SIH drifts a few decimetres during its takeoff,
    before the service has control: measured from t_from, that drift is not counted as the start.)"""
    track = [s for s in truth if t_from is None or s[0] >= t_from]
    if not track:
        return {"t_truth_s": None}
    _, e0, n0 = track[0]
    t_go = next((t for t, e, n in track if math.hypot(e - e0, n - n0) > start_m), None)
    if t_go is None:
        return {"t_truth_s": None}
    t_in = next((t for t, e, n in track if t >= t_go and math.hypot(e - goal[0], n - goal[1]) < ARRIVE_M), None)
    best = min(math.hypot(e - goal[0], n - goal[1]) for t, e, n in track if t >= t_go)
    return {"t_truth_s": round(t_in - t_go, 2) if t_in is not None else None,
            "truth_closest_to_goal_m": round(best, 3)}


def height_stats(samples: list[tuple[float, float]], t0: float | None, t1: float) -> dict[str, Any] | None:
    """Heights (wall, m above the ground/home) between t0 and t1: min, median, max, the time spent below 0.3 m and
    the ground touches (below 0.05 m after having been above 0.3 m: the vehicle sat down mid-flight)."""
    hs = [(t, h) for t, h in samples if t0 is not None and t0 <= t <= t1]
    if not hs:
        return None
    vals = sorted(h for _, h in hs)
    touches, up, low_s = 0, False, 0.0
    for (ta, ha), (tb, _) in itertools.pairwise(hs):
        if ha > 0.3:
            up = True
        elif ha < 0.05 and up:
            touches, up = touches + 1, False
        if ha < 0.3:
            low_s += tb - ta
    return {"min": round(vals[0], 3), "median": round(vals[len(vals) // 2], 3), "max": round(vals[-1], 3),
            "below_0_3_s": round(low_s, 2), "ground_touches": touches}


def realtime_factor(stamps: list[tuple[float, float]], t0: float | None, t1: float,
                    window_s: float = 5.0) -> dict[str, Any] | None:
    """How well the SITL kept real time between t0 and t1: (wall, autopilot boot s) pairs -> the autopilot's
    seconds per wall second overall and in the worst window_s window (1.0: real time; a starved SITL falls behind)."""
    pts = [(w, b) for w, b in stamps if t0 is not None and t0 <= w <= t1]
    if len(pts) < 2 or pts[-1][0] - pts[0][0] < 1.0:
        return None
    worst, j = math.inf, 0
    for i in range(len(pts)):
        while j < len(pts) - 1 and pts[j][0] - pts[i][0] < window_s:
            j += 1
        if pts[j][0] - pts[i][0] >= window_s * 0.9:
            worst = min(worst, (pts[j][1] - pts[i][1]) / (pts[j][0] - pts[i][0]))
    overall = (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0])
    return {"overall": round(overall, 3), f"worst_{window_s:g}s": round(worst, 3) if math.isfinite(worst) else None}


def track_goal_approach(track: list[tuple[float, float, float, float]], goal: tuple[float, float, float],
                        t_from: float | None, t_arrived: float | None, t_end: float) -> dict[str, Any]:
    """The same test as goal_approach, on a (wall, east, north, up-above-home) track (BendyRuler: the autopilot's
    estimate, the frame its pilot judges arrival in): entries within ARRIVE_M, leaving beyond LEAVE_M before the
    arrival, and leaving beyond LEAVE_M after it (while held). circled: any of those, or near but never arrived."""
    inside = left_before = left_after = False
    entries, near_t = 0, None
    max_after = 0.0
    for t, e, n, u in track:
        if t_from is None or t < t_from or t > t_end:
            continue
        d = math.dist((e, n, u), goal)
        if t_arrived is not None and t >= t_arrived:
            max_after = max(max_after, d)
        if d < ARRIVE_M and not inside:
            inside, entries, near_t = True, entries + 1, near_t or t
        elif d > LEAVE_M and inside:
            inside = False
            if t_arrived is None or t < t_arrived:
                left_before = True
            else:
                left_after = True
    return {"entries_within_0_3": entries, "left_before_arrival": left_before, "left_after_arrival": left_after,
            "max_dist_after_arrival_m": round(max_after, 3) if t_arrived is not None else None,
            "circled": left_before or left_after or (near_t is not None and t_arrived is None)}


def git_state() -> dict[str, Any]:
    """The service's code as flown: the commit and the files others were editing at the time."""
    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    src = os.environ.get("COMPANION_SRC")
    if src:
        pinned = (Path(src) / "COMMIT").read_text().strip() if (Path(src) / "COMMIT").exists() else "?"
        return {"commit": pinned, "pinned_src": src, "repo_head": git("rev-parse", "HEAD")}
    return {"commit": git("rev-parse", "HEAD"),
            "dirty": git("status", "--short", "--", "companion", "hil_bridge").splitlines()}


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {path}", file=sys.stderr)
