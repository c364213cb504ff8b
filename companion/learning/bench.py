"""`companion bench gnn`: the GNN's per-tick inference time and the training simulator's throughput.

Inference: GnnPlanner.plan on one core (DVZ from a cloud of sensed points, ground, network), p50/p99
per tick at the default 72 x 36 grid and at the thesis's 360 x 180 (random weights: timing only).
Throughput: member-steps per second (one member advanced one 20 Hz control step: ray casts, DVZ,
network, physics), the vectorised simulator beside hil_bridge's PyBullet world flown one member at a
time (rayTestBatch over the same grid, the same DVZ and network, the bridge's autopilot and 240 Hz
physics), in one run on one machine, so the ratio is what counts.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np
import torch

from companion.core.state import Obstacles, VehicleState
from companion.learning.evaluators import fly_chunk, resolve_device
from companion.learning.sim import SimConfig
from companion.perception.dvz import DvzGrid, DvzParams
from companion.planning.gnn import GnnArch, GnnModel, Policy, init_genomes, policy_step
from companion.planning.gnn_planner import GnnPlanner
from companion.vehicle.airframe import load_airframe
from companion.vehicle.batched import climb_thrust_n
from companion.world.batch import WorldConfig, Worlds, sample_worlds
from companion.world.scenario import Scenario

TARGETS = {"inference p99 ms at 72x36": 2.0, "training speed-up over PyBullet": 50.0}


def bench_inference(n_theta: int, n_phi: int, ticks: int = 400, seed: int = 0) -> dict[str, float]:
    """Per-tick GnnPlanner.plan time on one core, with 600 sensed points around the vehicle."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        arch = GnnArch(n_theta=n_theta, n_phi=n_phi).validate()
        g = torch.Generator().manual_seed(seed)
        model = GnnModel(arch, init_genomes(arch, 1, g)[0], {}, 1e9, "ardrone2-indoor", {})
        planner = GnnPlanner(model)
        rng = np.random.default_rng(seed)
        pts = rng.uniform([-4, -4, 0.2], [4, 4, 2.5], size=(600, 3))
        obstacles = Obstacles(points_m=pts)
        goal = np.array([0.0, 8.0, 1.0])
        samples = np.empty(ticks)
        for i in range(ticks + 20):
            st = VehicleState.at(rng.uniform([-1, -1, 0.8], [1, 1, 1.5]), rng.uniform(-1, 1, 3), t_s=float(i))
            t0 = time.perf_counter_ns()
            planner.plan(st, obstacles, goal)
            if i >= 20:                                 # warm-up excluded
                samples[i - 20] = (time.perf_counter_ns() - t0) / 1e6
        return {"p50_ms": float(np.percentile(samples, 50)), "p99_ms": float(np.percentile(samples, 99)),
                "mean_ms": float(samples.mean())}
    finally:
        torch.set_num_threads(threads)


def _xyz(v: torch.Tensor) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v.tolist())
    return x, y, z


def pybullet_member_steps(policy: Policy, genome: torch.Tensor, worlds: Worlds, steps: int) -> dict[str, float]:
    """One member flown in hil_bridge's PyBullet world for `steps` control steps; steps per second."""
    from hil_bridge.autopilot import Autopilot, OffboardSetpoint
    from hil_bridge.modes import Mode
    from hil_bridge.params import ParamStore, param_specs
    from hil_bridge.physics import Physics

    af = policy.airframe
    scenario = Scenario(name="bench", description="training world 0", dims=3, start_m=_xyz(worlds.start[0]),
                        goal_m=_xyz(worlds.goal[0]), obstacles=tuple(worlds.obstacles(0)))
    ph = Physics(scenario, af, spawn_on_ground=False)
    ap = Autopilot(af, ParamStore(param_specs(af)), ph)
    start = worlds.start[0].double().numpy()
    for k in range(int(1.1 * 240)):
        if k % 12 == 0:
            ap.offboard_setpoint(OffboardSetpoint("pos", ph.t_s, pos_m=start))
        ph.step(ap.update(ph.state(), ph.contacts()))
    ap.request_mode(Mode.OFFBOARD)
    dirs = policy.grid.directions(torch.float32)
    flat = dirs.reshape(-1, 3).double().numpy()
    goal = worlds.goal[:1]
    hist: torch.Tensor | None = None
    per_tick = 240 // 20
    t0 = time.perf_counter()
    for _ in range(steps):
        st = ph.state()
        yaw = st.euler_rad[2]
        c, s = np.cos(yaw), np.sin(yaw)
        d_world = np.column_stack([c * flat[:, 0] - s * flat[:, 1], s * flat[:, 0] + c * flat[:, 1], flat[:, 2]])
        speed = float(np.linalg.norm(st.vel_mps))
        reach = float(policy.dvz.max_extent(torch.tensor(speed)))
        frac = ph.ray_test(np.repeat(st.pos_m[None], len(flat), axis=0), st.pos_m + d_world * reach)
        ranges = torch.tensor(np.where(frac < 1.0, frac * reach, np.inf), dtype=torch.float32)
        pos = torch.tensor(st.pos_m, dtype=torch.float32)[None]
        vel = torch.tensor(st.vel_mps, dtype=torch.float32)[None]
        att = torch.tensor([st.euler_rad], dtype=torch.float32)
        # the bridge's rays see the ground plane too: no closed-form ground (height None)
        tick = policy_step(policy, genome[None], hist, ranges[None], dirs, None, pos, vel, att, goal)
        hist = tick.hist
        rate_t, climb_t = policy.command(tick.out.double())
        rates = np.array([float(rate_t[0, 0]), float(rate_t[0, 1]), 0.0])
        cos_tilt = torch.tensor(float(np.cos(st.euler_rad[0]) * np.cos(st.euler_rad[1])))
        thrust = climb_thrust_n(climb_t[0], torch.tensor(float(st.vel_mps[2])), cos_tilt, af)
        ap.offboard_setpoint(OffboardSetpoint("rates", ph.t_s, rates_rad_s=rates,
                                              thrust=float(thrust) / af.max_thrust_n))
        for _ in range(per_tick):
            ph.step(ap.update(ph.state(), ph.contacts()))
    wall = time.perf_counter() - t0
    ph.close()
    return {"member_steps": steps, "wall_s": wall, "member_steps_per_s": steps / wall}


def bench_gnn(members: int = 400, n_worlds: int = 3, seconds: float = 4.0, pybullet_steps: int = 100,
              seed: int = 0, threads: int = 0, device: str = "cpu") -> dict[str, Any]:
    """Both benchmarks; `device` is where the vectorised simulator flies ("auto", "cpu", "cuda")."""
    if threads:
        torch.set_num_threads(threads)
    infer = {"72x36": bench_inference(72, 36), "360x180": bench_inference(360, 180, ticks=100)}
    arch = GnnArch()
    policy = Policy(arch, DvzParams(), load_airframe())
    g = torch.Generator().manual_seed(seed)
    worlds = sample_worlds(n_worlds, WorldConfig(), g)
    genomes = init_genomes(arch, members, g)
    t0 = time.perf_counter()
    res = fly_chunk(policy, genomes, worlds, SimConfig(episode_s=seconds), False, device)   # results copied back
    wall = time.perf_counter() - t0
    vec: dict[str, Any] = {"device": str(resolve_device(device)), "members": members, "worlds": n_worlds,
                           "member_steps": res.member_steps, "wall_s": wall,
                           "member_steps_per_s": res.member_steps / wall}
    pyb = pybullet_member_steps(policy, genomes[0], worlds, pybullet_steps)
    ratio = vec["member_steps_per_s"] / pyb["member_steps_per_s"]
    return {"machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                        "python": platform.python_version(), "torch": torch.__version__,
                        "processor": platform.processor() or platform.machine()},
            "grid": f"{DvzGrid().n_theta}x{DvzGrid().n_phi}", "inference": infer,
            "training": {"vectorised": vec, "pybullet_one_member": pyb, "speed_up": ratio},
            "targets": TARGETS,
            "checks": {"inference p99 ms at 72x36": infer["72x36"]["p99_ms"], "training speed-up over PyBullet": ratio}}


def format_gnn_bench(data: dict[str, Any]) -> str:
    i, t = data["inference"], data["training"]
    lines = ["GNN inference per tick (one core)      p50 ms    p99 ms"]
    for grid, r in i.items():
        lines.append(f"  {grid:<36} {r['p50_ms']:>7.3f} {r['p99_ms']:>9.3f}")
    v, p = t["vectorised"], t["pybullet_one_member"]
    lines += ["", f"training member-steps/s at {data['grid']}:",
              f"  vectorised simulator ({v['members']} members x {v['worlds']} worlds, "
              f"{v.get('device', 'cpu')}): {v['member_steps_per_s']:,.0f}",
              f"  hil_bridge PyBullet, one member at a time:          {p['member_steps_per_s']:,.0f}",
              f"  speed-up: {t['speed_up']:.1f}x (target >= 50x)",
              f"inference p99 at 72x36: {i['72x36']['p99_ms']:.3f} ms (target <= 2 ms)"]
    return "\n".join(lines)
