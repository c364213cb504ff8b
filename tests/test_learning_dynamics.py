"""The training simulator's dynamics against hil_bridge's PyBullet closed loop under the same commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from companion.vehicle import batched as dynamics
from companion.vehicle.airframe import load_airframe
from companion.vehicle.batched import RateState, step, thrust_for
from companion.world.scenario import parse_scenario
from hil_bridge.autopilot import Autopilot, OffboardSetpoint
from hil_bridge.modes import Mode
from hil_bridge.params import ParamStore, param_specs
from hil_bridge.physics import Physics

AF = load_airframe()
TICK_HZ = 20


def _commands(n: int) -> list[tuple[float, float, float]]:
    """A busy sequence: roll, pitch and climb steps of both signs, some held past the tilt limit."""
    out = []
    for k in range(n):
        t = k / TICK_HZ
        p = 1.2 * math.sin(1.3 * t) * (1 if (k // 7) % 2 else -0.5)
        q = 1.0 * math.sin(0.9 * t + 0.5) + (1.4 if 20 <= k < 30 else 0.0)
        climb = 0.6 * math.sin(0.7 * t)
        out.append((p, q, climb))
    return out


def _bridge(cmds: list[tuple[float, float, float]]) -> np.ndarray:
    sc = parse_scenario({"name": "t", "start_m": [0, 0, 3], "goal_m": [0, 5, 3], "obstacle": []}, "t")
    ph = Physics(sc, AF, spawn_on_ground=False)
    ap = Autopilot(AF, ParamStore(param_specs(AF)), ph)
    for k in range(int(1.1 * 240)):                      # stream, then enter offboard, as the service does
        if k % 12 == 0:
            ap.offboard_setpoint(OffboardSetpoint("pos", ph.t_s, pos_m=np.array([0.0, 0.0, 3.0])))
        ph.step(ap.update(ph.state(), ph.contacts()))
    assert ap.request_mode(Mode.OFFBOARD) is None
    pos = []
    per_tick = 240 // TICK_HZ
    for p, q, climb in cmds:
        st = ph.state()
        pos.append(st.pos_m.copy())
        roll, pitch, _ = st.euler_rad
        thrust = float(dynamics.climb_thrust_n(torch.tensor(climb), torch.tensor(float(st.vel_mps[2])),
                                               torch.tensor(math.cos(roll) * math.cos(pitch)), AF))
        ap.offboard_setpoint(OffboardSetpoint("rates", ph.t_s, rates_rad_s=np.array([p, q, 0.0]),
                                              thrust=thrust / AF.max_thrust_n))
        for _ in range(per_tick):
            ph.step(ap.update(ph.state(), ph.contacts()))
    return np.array(pos) - np.array([0.0, 0.0, 3.0])


def _sim(cmds: list[tuple[float, float, float]], substeps: int) -> np.ndarray:
    s = RateState.hover(torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64), AF)
    pos = []
    for p, q, climb in cmds:
        pos.append(s.pos[0].numpy().copy())
        thrust = thrust_for(s, torch.tensor([climb], dtype=torch.float64), AF)
        rates = torch.tensor([[p, q]], dtype=torch.float64)
        for _ in range(substeps):
            s = step(s, rates, thrust, AF, 1.0 / (TICK_HZ * substeps))
    return np.array(pos) - np.array([0.0, 0.0, 3.0])


def test_the_bridge_and_the_simulator_command_the_same_motors() -> None:
    """From one PyBullet state, tilted past the limit and turning, the bridge's rate mode (its parameters on
    the shared loops) and the training dynamics' firmware (the batched mirror) ask the motors for the same."""
    import pybullet as pb

    from companion.core.frames import euler_to_quat

    sc = parse_scenario({"name": "t", "start_m": [0, 0, 3], "goal_m": [0, 5, 3], "obstacle": []}, "t")
    ph = Physics(sc, AF, spawn_on_ground=False)
    ap = Autopilot(AF, ParamStore(param_specs(AF)), ph)
    q = euler_to_quat(AF.max_tilt_rad + 0.05, -0.1, 0.4)                      # w, x, y, z: roll past the limit
    pb.resetBasePositionAndOrientation(ph.vehicle, [0, 0, 3], [q[1], q[2], q[3], q[0]], physicsClientId=ph.cid)
    pb.resetBaseVelocity(ph.vehicle, [0.5, 0.0, -0.2], [0.3, -0.4, 0.0], physicsClientId=ph.cid)
    st = ph.state()
    for rates in ([1.2, -0.8, 0.0], [-1.2, 0.8, 0.0]):                        # outward (pulled back), inward
        thrust = 0.6
        bridge = ap.fly_rates(st, OffboardSetpoint("rates", st.t_s, rates_rad_s=np.array(rates), thrust=thrust))
        att = torch.tensor([st.euler_rad[:2]], dtype=torch.float64)
        inertia = dynamics._constants(AF, torch.float64, torch.device("cpu"))[2]
        sp = torch.cat([dynamics.pull_back(torch.tensor([rates[:2]], dtype=torch.float64), att, AF.max_tilt_rad),
                        torch.zeros(1, 1, dtype=torch.float64)], dim=1)
        torque = dynamics.rate_torque_nm(inertia, sp, torch.tensor([st.rates_f], dtype=torch.float64))
        sim = dynamics.allocate(torch.tensor([thrust * AF.max_thrust_n], dtype=torch.float64), torque, AF)
        assert bridge == pytest.approx(sim[0].tolist(), abs=1e-12)
        assert max(bridge) - min(bridge) > 0.05                                   # torques, not a bare collective


def test_same_commands_same_flight_as_the_bridge() -> None:
    """Over 3 s of aggressive rate and climb commands (the vehicle travels 6 m, tilts to the limit,
    saturates the mixer), open loop: at the bridge's 240 Hz the simulator stays within 1 cm of
    PyBullet, at the training rate (120 Hz) within 10 cm.

    Why 10 cm is enough: the policy is closed-loop at 20 Hz and corrects drift every tick, and 10 cm
    after 3 s open-loop is half the vehicle's 0.2 m collision radius, a third of the 0.3 m goal
    tolerance, and under one 5-degree DVZ cell beyond 1.2 m.
    """
    cmds = _commands(3 * TICK_HZ)
    ref = _bridge(cmds)
    travel = np.linalg.norm(ref, axis=1).max()
    err_240 = np.linalg.norm(ref - _sim(cmds, substeps=12), axis=1)
    err_120 = np.linalg.norm(ref - _sim(cmds, substeps=6), axis=1)
    print(f"travel {travel:.2f} m, max error {err_240.max():.4f} m at 240 Hz, {err_120.max():.3f} m at 120 Hz")
    assert travel > 5.0
    assert err_240.max() < 0.01
    assert err_120.max() < 0.10
