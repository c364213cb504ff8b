"""`companion evaluate --sim sitl`: hil_bridge (lockstep) and the service as separate processes over
UDP loopback, flying a scenario; the metrics come from the bridge's ground truth.

The service auto-engages (arms, takes off to the scenario's start altitude, streams, switches to
OFFBOARD) and flies from the bridge's simulated rangefinders. The flight is timed from the moment
OFFBOARD takes effect, and scripted obstacles start moving then too (bridge `motion_start =
"offboard"`), so a scenario means the same in SITL as in the fast harness.

The bridge flies an autopilot profile (`autopilot_profile`: px4 by default, ardupilot, or ardrone, the
bridge's own AR.Drone-style cascade). The px4 and ardupilot profiles fly a drifting, noisy position estimate
as real autopilots do: the goal is a point in the vehicle's local frame, so it is reached when the
autopilot's estimate (the ground truth's est_* columns, what the service also sees) is within tolerance of it;
clearance and collisions are the truth's.

What the vehicle carries (`sensors`, SENSORS): "scan", the bridge's 360-degree scanner (and its 3-D scanner on
Zenoh for a 3-D planner); "depth", the bridge's forward depth camera alone ([depth] on, [sensors] scan off),
heard by the service as ROS 2 images on Zenoh ([perception.depth] on, loopback TCP); "depth+scan", both. The
camera stamps its frames with the simulation's clock and the service reads them on the autopilot's.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.extras import require
from companion.core.state import FloatArray
from companion.core.tomlio import write_toml
from companion.eval.harness import FlightRecord
from companion.eval.launch import Method, start, stop_processes, terminate
from companion.eval.metrics import Metrics, compute_metrics
from companion.vehicle.profile import load_profile
from companion.world.scenario import Scenario, load_scenario

GT_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "w1_rad_s", "w2_rad_s", "w3_rad_s", "w4_rad_s")
EST_COLUMNS = ("est_x_m", "est_y_m", "est_z_m")      # the autopilot's position estimate (the truth without errors)
DEFAULT_AUTOPILOT_PROFILE = "px4"
SENSORS = ("scan", "depth", "depth+scan")
_profile_in_force: ContextVar[str] = ContextVar("autopilot_profile", default=DEFAULT_AUTOPILOT_PROFILE)


@contextlib.contextmanager
def autopilot_profile(name: str | None) -> Iterator[None]:
    """fly_sitl calls within fly `name` when they name no profile themselves (None: leave the default); the
    command line's --autopilot-profile reaches the harness this way through the evaluation in between."""
    if name is None:
        yield
        return
    load_profile(name)                       # an unknown name fails here, in one line naming those known
    token = _profile_in_force.set(name)
    try:
        yield
    finally:
        _profile_in_force.reset(token)


def _free_port_tcp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# how often the ground truth is read while flying: at 40x real time 20 ms is 0.8 simulated s the bridge flies on
# past the end before it is told to stop
TAIL_POLL_S = 0.02


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class SitlResult(FlightRecord):
    scenario: Scenario
    t_s: FloatArray
    pos_m: FloatArray
    obstacle_pos_m: FloatArray
    clearance_m: FloatArray
    closest_index: int
    metrics: Metrics
    wall_s: float
    sim_s: float
    engaged_at_s: float | None
    failsafes: dict[str, int]
    planner_errors: int = 0
    autopilot_profile: str = DEFAULT_AUTOPILOT_PROFILE
    est_pos_m: FloatArray | None = None       # the autopilot's position estimate beside pos_m


class _Tail:
    """Reads complete new lines of a CSV that another process is still writing."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.header: list[str] | None = None
        self.rest = ""

    def read(self) -> list[list[str]]:
        if not self.path.exists():
            return []
        with self.path.open() as f:
            f.seek(self.offset)
            chunk = f.read()
            self.offset = f.tell()
        text = self.rest + chunk
        lines = text.split("\n")
        self.rest = lines.pop()
        rows = [ln.split(",") for ln in lines if ln]
        if self.header is None and rows:
            self.header = rows.pop(0)
        return rows


def fly_sitl(scenario_name: str, planner: str, *, seed: int | None = None, preset: str | None = None,
             overrides: dict[str, float] | None = None, max_time_s: float | None = None,
             workdir: str | Path | None = None, wall_timeout_s: float = 900.0, model: str | None = None,
             grid: str | None = None, progress: Callable[[float], None] | None = None,
             launch: Method | None = None, autopilot_profile: str | None = None, sensors: str = "scan") -> SitlResult:
    """Fly one scenario in SITL and measure it from the bridge's ground truth.

    Without `workdir` the configs, logs and ground truth go to a temporary folder that is removed once
    the flight is measured (or interrupted with Ctrl-C) and kept, its path printed, when anything fails.
    `progress` is told the simulated seconds flown since OFFBOARD took effect. `launch`: how the bridge and the
    service start (companion.eval.launch: forked from a preloaded fork server by default, "exec" for a fresh
    interpreter each). `autopilot_profile`: the bridge's (None: px4, or what `autopilot_profile()` set).
    `sensors`: what the vehicle carries (the module's docstring)."""
    require("evaluate --sim sitl (hil-bridge)", "sim")
    if sensors not in SENSORS:
        raise ValueError(f"--sensors {sensors!r} must be one of {', '.join(SENSORS)}")
    if "depth" in sensors:
        require(f"evaluate --sim sitl --sensors {sensors}", "ros2")
    scenario = load_scenario(scenario_name, seed)
    profile = autopilot_profile or _profile_in_force.get()
    load_profile(profile)                    # fail before starting anything
    if workdir is not None:
        return _fly(scenario_name, scenario, planner, Path(workdir), seed, preset, overrides, max_time_s,
                    wall_timeout_s, model, grid, progress, launch, profile, sensors)
    work = Path(tempfile.mkdtemp(prefix="companion-sitl-"))
    try:
        res = _fly(scenario_name, scenario, planner, work, seed, preset, overrides, max_time_s, wall_timeout_s,
                   model, grid, progress, launch, profile, sensors)
    except KeyboardInterrupt:
        shutil.rmtree(work, ignore_errors=True)        # the user stopped it: nothing to look into
        raise
    except BaseException as e:
        if str(work) not in str(e):
            print(f"companion: SITL files kept in {work}", file=sys.stderr)
        raise
    shutil.rmtree(work, ignore_errors=True)
    return res


def _fly(scenario_name: str, scenario: Scenario, planner: str, work: Path, seed: int | None, preset: str | None,
         overrides: dict[str, float] | None, max_time_s: float | None, wall_timeout_s: float, model: str | None,
         grid: str | None, progress: Callable[[float], None] | None, launch: Method | None,
         profile: str = DEFAULT_AUTOPILOT_PROFILE, sensors: str = "scan") -> SitlResult:
    work.mkdir(parents=True, exist_ok=True)
    bridge_port, client_port = _free_port(), _free_port()
    gt = work / "ground_truth.csv"
    flight = work / "flight.jsonl"
    for stale in (gt, flight):                # never read a previous run's files
        stale.unlink(missing_ok=True)
    scen_ref = scenario_name if not Path(scenario_name).exists() else str(Path(scenario_name).resolve())
    # 3-D planners (and the GNN's spherical DVZ) need 3-D sensing: the bridge's scanner on Zenoh
    three_d = planner.endswith("3d") or planner == "gnn"
    camera = "depth" in sensors
    zport = _free_port_tcp() if three_d or camera else 0
    vehicle = f"sitl{bridge_port}"
    bridge_tables: dict[str, dict[str, Any]] = {"params": {"MIS_TAKEOFF_ALT": scenario.start_m[2]},
                                                "autopilot": {"profile": profile}}
    service_tables: dict[str, dict[str, Any]] = {}
    if sensors == "depth":                   # the camera alone: no scanner of any kind
        bridge_tables["sensors"] = {"scan": False}
    elif three_d:
        bridge_tables["sensors"] = {"scan3d": True}
    if zport:
        bridge_tables["zenoh"] = {"enabled": True, "vehicle": vehicle, "listen": [f"tcp/127.0.0.1:{zport}"]}
        service_tables["telemetry"] = {"enabled": True, "connect": [f"tcp/127.0.0.1:{zport}"]}
    if camera:
        bridge_tables["depth"] = {"enabled": True, "stamp_clock": "sim"}
        service_tables["perception"] = {"depth": {"enabled": True, "stamp_clock": "autopilot"}}
    write_toml(work / "bridge.toml", {"scenario": scen_ref, "seed": seed, "lockstep": True, "ground_truth": str(gt),
                                       "motion_start": "offboard"},
                bridge_tables,
                {"link": [{"name": "offboard", "local_port": bridge_port, "remote_port": client_port,
                           "lockstep_client": True}]})
    write_toml(work / "service.toml", {"vehicle": vehicle, "lockstep": True, "goal_m": list(scenario.goal_m),
                                        "goal_tolerance_m": scenario.goal_tolerance_m},
                {"mavlink": {"url": f"udpin:127.0.0.1:{client_port}"},
                 "planner": {"name": planner, "preset": preset or "", "params": overrides or {},
                             "model": str(Path(model).resolve()) if model else "", "grid": grid or ""},
                 "engage": {"auto": True, "takeoff_alt_m": scenario.start_m[2]},
                 "log": {"path": str(flight)}, **service_tables}, {})
    logs = [(work / "bridge.log").open("w"), (work / "service.log").open("w")]
    procs = [start(["hil_bridge", "--config", str(work / "bridge.toml")], logs[0], launch),
             start(["companion", "run", "--config", str(work / "service.toml")], logs[1], launch)]
    limit = max_time_s or scenario.max_time_s
    tail = _Tail(gt)
    rows: list[list[str]] = []
    engaged_at: float | None = None
    goal = scenario.goal
    gx, gy, gz = goal.tolist()
    tol2 = scenario.goal_tolerance_m ** 2
    wall0 = time.monotonic()
    done = False
    try:
        try:
            while not done:
                for p, log in zip(procs, ("bridge.log", "service.log"), strict=True):
                    if p.poll() is not None:
                        raise RuntimeError(f"the SITL {log[:-4]} exited early (status {p.returncode}): "
                                           f"{_last_line(work / log)}; see {work}/{log}")
                if time.monotonic() - wall0 > wall_timeout_s:
                    raise TimeoutError(f"SITL run took over {wall_timeout_s} s of wall time; see {work}")
                new = tail.read()
                if not new:
                    time.sleep(TAIL_POLL_S)
                    continue
                assert tail.header is not None
                h = {name: i for i, name in enumerate(tail.header)}
                # where the autopilot believes it is: the goal is in its frame (the truth in older files)
                ex, ey, ez = (h.get(c, h[t]) for c, t in zip(EST_COLUMNS, ("x_m", "y_m", "z_m"), strict=True))
                for r in new:
                    rows.append(r)
                    t = float(r[h["t_s"]])
                    if engaged_at is None and r[h["mode"]] == "OFFBOARD":
                        engaged_at = t
                    contact = r[h["contact"]].strip()
                    if contact and contact != "ground" and engaged_at is not None:
                        done = True
                    if engaged_at is not None:
                        if progress is not None:
                            progress(t - engaged_at)
                        # scalars (every row, in a process beside the two it watches): numpy's sum in its order
                        dx, dy, dz = float(r[ex]) - gx, float(r[ey]) - gy, float(r[ez]) - gz
                        if dx * dx + dy * dy + dz * dz <= tol2 or t - engaged_at >= limit:
                            done = True
                    if done:
                        break
        finally:                # the processes stop while the flight is measured from its ground truth
            terminate(procs)
        wall = time.monotonic() - wall0
        assert tail.header is not None and engaged_at is not None
        h = {name: i for i, name in enumerate(tail.header)}
        est_cols = [c if c in h else t for c, t in zip(EST_COLUMNS, ("x_m", "y_m", "z_m"), strict=True)]
        data = np.array([[float(r[h[c]]) for c in (*GT_COLUMNS, *est_cols)] for r in rows])
        contacts = [r[h["contact"]].strip() for r in rows]
        keep = data[:, 0] >= engaged_at
        t_abs = data[keep, 0]
        pos = data[keep, 1:4]
        rotors = data[keep, 4:8]
        est = data[keep, 8:11]
        collided = any(c and c != "ground" for c, k in zip(contacts, keep, strict=True) if k)
        world = scenario.world()
        # the bridge starts the obstacles' scripted motion when OFFBOARD takes effect, as the harness does at t = 0
        centres = world.centres_at(t_abs - engaged_at) if len(world) else np.zeros((len(t_abs), 0, 3))
        clear = world.surface_distance(pos, centres).min(axis=1) if len(world) else np.full(len(t_abs), np.inf)
        reached = bool(float(((est[-1] - goal) ** 2).sum()) <= tol2) and not collided
    finally:
        stop_processes(procs, logs)
    compute = _service_compute_us(flight)   # the service's flight log is whole once it has exited
    metrics = compute_metrics(t_abs - engaged_at, pos, clear, reached=reached, collided=collided,
                              compute_us=compute, rotor_speed=rotors)
    failsafes = _service_failsafes(work / "service.log")
    return SitlResult(scenario, t_abs - engaged_at, pos, centres, clear, int(np.argmin(clear)) if len(world) else -1,
                      metrics, wall, float(data[-1, 0]), engaged_at, failsafes, autopilot_profile=profile,
                      est_pos_m=est)


def _last_line(log: Path) -> str:
    """The last non-empty line a process wrote (its error, usually), for a one-line message."""
    with contextlib.suppress(OSError):
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
        if lines:
            return lines[-1][:300]
    return "no output"


def _service_compute_us(flight: Path) -> FloatArray:
    if not flight.exists():
        return np.zeros(0)
    vals = []
    for line in flight.read_text().splitlines():
        if '"compute_us"' not in line:                            # a hold record: not parsed
            continue
        with contextlib.suppress(json.JSONDecodeError):          # a last line cut by the service's stop
            rec = json.loads(line)
            if "compute_us" in rec:                              # planned ticks (holds have none)
                vals.append(rec["compute_us"])
    return np.asarray(vals, dtype=np.float64)


def _service_failsafes(log: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if "failsafe " in line:
                key = line.split("failsafe ", 1)[1].split()[0]
                out[key] = out.get(key, 0) + 1
    return out
