"""Benchmark hil_bridge: steps per second and real-time factor, headless, default sensors.

    python bench/benchmarks/bridge_bench.py [--seconds 30] [--runs 3] [--gpd PATH_TO_gym-pybullet-drones]
                                            [--gpd-python PY] [--json FILE]

Modes measured in one run on one machine:
- free: the bridge stepping as fast as it can (no pacing), sensors at 20 Hz, MAVLink on both links
- realtime: the default real-time clock (should hold 1.0x)
- lockstep: `--lockstep` with a pymavlink client in another process answering every
  LOCAL_POSITION_NED with a position setpoint, as the companion service does in SITL
- lockstep_service: the same with the real service (`companion run`, apf-cc, its defaults) flying
  line-of-obstacles: auto-engagement, the flight, then holding at the goal
- gym-pybullet-drones, two ways:
  - "pid.py": its own `examples/pid.py`, one drone, headless, timed by what it prints (the first
    comparison's method: its default obstacles are loaded and it prints two lines per control step);
  - "fair": its CtrlAviary and DSLPIDControl stepped in-process with obstacles off and no output, one
    drone hovering at 1 m and flying to the same point as our lockstep client along a 3 s ramp (a
    2 m step from the ground flips its PID), timed with perf_counter around the loop only
    (scene loading excluded, as for ours); at control 240 Hz (a controller update every physics step, as
    our autopilot runs) and at its default 48 Hz.
Each figure is the median of --runs runs in this invocation; every run is listed.
What a step costs, per side: ours = one PyBullet stepSimulation with contacts, the emulated autopilot
(position/velocity/attitude/rate loops, mixer, motor lag) on Python floats, the rangefinders' ray batch
every 1/20 s (72 x 1 scan, 1 down + 1 forward beam, on PyBullet's rayTestBatch), MAVLink encoding and UDP
sends of the streams due (LOCAL_POSITION_NED 50 Hz, ATTITUDE_QUATERNION 50 Hz, ...) on two links and
the ground-truth CSV row; gym-pybullet-drones = one stepSimulation, its force/torque model (thrust and
drag torque per motor from RPM) and, per control step, its kinematics readout and the DSL PID (numpy,
scipy Rotation); no sensors, no I/O.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]   # bench/<folder>/this.py -> the repository
sys.path.insert(0, str(ROOT))

from hil_bridge.bridge import Bridge  # noqa: E402
from hil_bridge.config import BridgeConfig  # noqa: E402
from hil_bridge.mavlink_link import Link, LinkConfig  # noqa: E402

CLIENT = r'''
import sys, time
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M
port, until = int(sys.argv[1]), float(sys.argv[2])
c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=196,
                               dialect="ardupilotmega")
c.wait_heartbeat(timeout=30)       # a lockstep bridge steps once its client has spoken; until then it beats
c.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
sent = 0
entered = False
while True:
    m = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    if m is None:
        break
    c.mav.set_position_target_local_ned_send(m.time_boot_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                             2.0, 1.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    sent += 1
    if not entered and m.time_boot_ms > 1200:
        c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        entered = True
    if m.time_boot_ms / 1000.0 >= until:
        break
print(sent)
'''


def _links(remote: int, local: int) -> tuple[LinkConfig, ...]:
    return (LinkConfig("offboard", local, remote, lockstep_client=True),
            LinkConfig("gcs", local + 1, remote + 1, profile="gcs"))


def free(seconds: float) -> dict[str, float]:
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv"), links=_links(34540, 34580))
    b = Bridge.create(cfg)
    n = int(seconds * cfg.physics_hz)
    t0 = time.perf_counter()
    for _ in range(n):
        b.step()
    wall = time.perf_counter() - t0
    b.close()
    return {"steps_per_s": n / wall, "real_time_factor": seconds / wall}


def realtime(seconds: float) -> dict[str, float]:
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv", duration_s=seconds),
                  links=_links(35540, 35580))
    b = Bridge.create(cfg)
    t0 = time.perf_counter()
    b.run()
    wall = time.perf_counter() - t0
    b.close()
    return {"steps_per_s": b.steps / wall, "real_time_factor": b.clock.t_s / wall}


def _note_first_message(b: Bridge) -> list[tuple[float, float]]:
    """A list that gets the (wall, simulated) time the bridge first hears its client, by wrapping its poll."""
    heard: list[tuple[float, float]] = []
    poll = b.face.poll

    def timed_poll(links: list[Link] | None = None) -> int:
        n = poll(links)
        if n and not heard:
            heard.append((time.perf_counter(), b.clock.t_s))
        return n

    b.face.poll = timed_poll  # type: ignore[method-assign]
    return heard


def lockstep(seconds: float) -> dict[str, float]:
    """Lockstep with the client in another process; timed from the client's first message.

    Until the client process has started (Python and pymavlink imports) the bridge can only wait, so
    the headline figure starts the clock when the client is first heard; the figure with the client's
    start-up included is reported beside it.
    """
    cfg = replace(BridgeConfig(spawn="start", ground_truth="/tmp/bench_gt.csv", lockstep=True, duration_s=seconds),
                  links=_links(36540, 36580))
    b = Bridge.create(cfg)
    heard = _note_first_message(b)
    client = subprocess.Popen([sys.executable, "-c", CLIENT, "36540", str(seconds)], stdout=subprocess.PIPE, text=True)
    t0 = time.perf_counter()
    b.run()
    t1 = time.perf_counter()
    out = client.communicate(timeout=30)[0].strip()
    b.close()
    w0, s0 = heard[0] if heard else (t0, 0.0)
    steps_after = (b.clock.t_s - s0) * cfg.physics_hz
    return {"steps_per_s": steps_after / (t1 - w0), "real_time_factor": (b.clock.t_s - s0) / (t1 - w0),
            "real_time_factor_incl_client_start": b.clock.t_s / (t1 - t0), "client_start_wall_s": w0 - t0,
            "setpoints": float(out or 0), "offboard": float(b.autopilot.mode.name == "OFFBOARD")}


def service_toml(work: Path, scenario: str, planner: str, port: int) -> Path:
    """work/service.toml for a lockstep service flying the scenario's goal with `planner`'s defaults, auto-engaging,
    on udpin:127.0.0.1:port, its flight log in work."""
    from companion.world.scenario import load_scenario

    sc = load_scenario(scenario)
    path = work / "service.toml"
    path.write_text(
        f'lockstep = true\ngoal_m = {list(sc.goal_m)}\ngoal_tolerance_m = {sc.goal_tolerance_m}\n'
        f'[mavlink]\nurl = "udpin:127.0.0.1:{port}"\n[planner]\nname = "{planner}"\n'
        f'[engage]\nauto = true\ntakeoff_alt_m = {sc.start_m[2]}\n[log]\npath = "{work}/flight.jsonl"\n')
    return path


def lockstep_service(seconds: float, planner: str = "apf-cc", scenario: str = "line-of-obstacles",
                     ports: tuple[int, int] | None = None) -> dict[str, float]:
    """Lockstep with the real service (`companion run`, another process) flying the scenario's goal with the
    default planner: auto-engagement (arm, takeoff, offboard), the cruise command, then holding at the goal.
    Timed from the service's first message (and, beside it, from the bridge's start). `ports`: the service's
    port and the bridge's offboard port (each GCS link takes the port after); default 37540 and 37580."""
    from companion.world.scenario import load_scenario

    sc = load_scenario(scenario)
    remote, local = ports or (37540, 37580)
    takeoff = (("MIS_TAKEOFF_ALT", sc.start_m[2]),)
    cfg = replace(BridgeConfig(scenario=scenario, ground_truth="/tmp/bench_gt.csv", lockstep=True,
                               duration_s=seconds, motion_start="offboard", params=takeoff),
                  links=_links(remote, local))
    work = Path(tempfile.mkdtemp(prefix="bench-lockstep-"))
    toml = service_toml(work, scenario, planner, remote)
    b = Bridge.create(cfg)
    heard = _note_first_message(b)
    svc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(toml)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.perf_counter()
    try:
        b.run()
        t1 = time.perf_counter()
        st = b.physics.state()
    finally:
        svc.send_signal(signal.SIGINT)
        svc.wait(30)
        b.close()
    w0, s0 = heard[0] if heard else (t0, 0.0)
    return {"real_time_factor": (b.clock.t_s - s0) / (t1 - w0),
            "real_time_factor_incl_service_start": b.clock.t_s / (t1 - t0), "service_start_wall_s": w0 - t0,
            "offboard": float(b.autopilot.mode.name == "OFFBOARD"),
            "goal_distance_m": float(np.linalg.norm(st.pos_m - sc.goal))}


def gym_pybullet_drones(root: str, python: str, seconds: float) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": root}
    cmd = [python, "-m", "gym_pybullet_drones.examples.pid", "--num_drones", "1", "--gui", "False", "--plot", "False",
           "--duration_sec", str(int(seconds)), "--output_folder", "/tmp/gpd-out"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd="/tmp")
    wall = time.perf_counter() - t0
    found = re.findall(r"wall-clock time ([0-9.]+)s, simulation time ([0-9.]+)s@(\d+)Hz \(([0-9.]+)x\)", r.stdout)
    loop_wall, sim, hz, _ = (float(v) for v in found[-1])
    return {"steps_per_s": sim * hz / loop_wall, "real_time_factor": sim / loop_wall,
            "process_wall_s": wall}


GPD_FAIR = r'''
import contextlib, io, json, sys, time
import numpy as np
from gym_pybullet_drones.control.DSLPIDControl import DSLPIDControl
from gym_pybullet_drones.envs.CtrlAviary import CtrlAviary
from gym_pybullet_drones.utils.enums import DroneModel, Physics
seconds, ctrl_hz = float(sys.argv[1]), int(sys.argv[2])
with contextlib.redirect_stdout(io.StringIO()):        # its constructor prints the drone's parameters
    env = CtrlAviary(drone_model=DroneModel.CF2X, num_drones=1, initial_xyzs=np.array([[0.0, 0.0, 1.0]]),
                     physics=Physics.PYB, pyb_freq=240, ctrl_freq=ctrl_hz, gui=False, obstacles=False,
                     user_debug_gui=False)
    ctrl = DSLPIDControl(drone_model=DroneModel.CF2X)
    obs, _ = env.reset()
action = np.zeros((1, 4))
start, goal, rpy = np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, 1.0]), np.zeros(3)
n = int(seconds * ctrl_hz)
t0 = time.perf_counter()
for i in range(n):      # hovering at 1 m, then to the lockstep client's point along a 3 s ramp (a step flips it)
    obs, _, _, _, _ = env.step(action)
    target = start + min(i / ctrl_hz / 3.0, 1.0) * (goal - start)
    action[0, :], _, _ = ctrl.computeControlFromState(control_timestep=env.CTRL_TIMESTEP, state=obs[0],
                                                      target_pos=target, target_rpy=rpy)
wall = time.perf_counter() - t0
env.close()
print(json.dumps({"steps_per_s": n * env.PYB_STEPS_PER_CTRL / wall, "real_time_factor": seconds / wall,
                  "distance_to_target_m": float(np.linalg.norm(obs[0][:3] - goal))}))
'''


def gym_pybullet_drones_fair(root: str, python: str, seconds: float, ctrl_hz: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": root}
    r = subprocess.run([python, "-c", GPD_FAIR, str(seconds), str(ctrl_hz)], env=env, capture_output=True,
                       text=True, check=True, cwd="/tmp")
    out: dict[str, float] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def _median(runs: list[dict[str, float]]) -> dict[str, float]:
    """Each figure's median over runs, and the real-time factor of every run."""
    out = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out["runs"] = len(runs)
    for i, r in enumerate(runs):
        out[f"run{i + 1}_x"] = r["real_time_factor"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--gpd", help="a checkout of gym-pybullet-drones (not part of this project)")
    ap.add_argument("--gpd-python", default=sys.executable, help="python with its dependencies")
    ap.add_argument("--runs", type=int, default=3, help="runs per mode; each figure is their median")
    ap.add_argument("--json")
    args = ap.parse_args()
    modes = {"free": lambda: free(args.seconds), "lockstep": lambda: lockstep(args.seconds),
             "lockstep_service": lambda: lockstep_service(args.seconds)}
    if args.gpd:
        gpd, py, sec = args.gpd, args.gpd_python, args.seconds
        modes["gym_pybullet_drones_pid"] = lambda: gym_pybullet_drones(gpd, py, sec)
        modes["gym_pybullet_drones_fair_ctrl240"] = lambda: gym_pybullet_drones_fair(gpd, py, sec, 240)
        modes["gym_pybullet_drones_fair_ctrl48"] = lambda: gym_pybullet_drones_fair(gpd, py, sec, 48)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in modes}
    for _ in range(args.runs):            # interleaved, so each side sees the same machine load
        for k, fn in modes.items():
            runs[k].append(fn())
    res: dict[str, dict[str, float]] = {k: _median(v) for k, v in runs.items()}
    res["realtime"] = realtime(min(args.seconds, 10.0))
    if args.gpd:
        x = {k: v["real_time_factor"] for k, v in res.items()}
        res["ratios"] = {"free_vs_gpd_pid_py (the first method)": x["free"] / x["gym_pybullet_drones_pid"],
                         "free_vs_gpd_fair_ctrl240": x["free"] / x["gym_pybullet_drones_fair_ctrl240"],
                         "free_vs_gpd_fair_ctrl48": x["free"] / x["gym_pybullet_drones_fair_ctrl48"],
                         "lockstep_vs_gpd_fair_ctrl240": x["lockstep"] / x["gym_pybullet_drones_fair_ctrl240"],
                         "lockstep_service_vs_gpd_fair_ctrl240":
                             x["lockstep_service"] / x["gym_pybullet_drones_fair_ctrl240"]}
    for k, v in res.items():
        print(f"{k:>34}: " + ", ".join(f"{a} {b:.2f}" for a, b in v.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
