"""The GNN's network, model files, planner and its attitude-rate setpoints in the harness and the service."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core.state import Obstacles, VehicleState
from companion.eval.harness import HarnessConfig, fly
from companion.planning.gnn import GnnArch, GnnModel, ModelError, forward, init_genomes, load_model
from companion.planning.gnn_planner import GnnPlanner
from companion.service.flightlog import replay
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import load_scenario
from tests.test_service import EMPTY, PX4_OFFBOARD, Rig, _cfg

ARCH = GnnArch()


def _model(path: Path, seed: int = 0, arch: GnnArch = ARCH) -> Path:
    g = torch.Generator().manual_seed(seed)
    GnnModel(arch, init_genomes(arch, 1, g)[0], {}, 20.0, "ardrone2-indoor", {"test": True}).save(path)
    return path


def test_model_file_errors_name_the_file_and_grid(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"nope\.pt.*72 x 36"):
        load_model(tmp_path / "nope.pt", (72, 36))
    p = _model(tmp_path / "m.pt")
    with pytest.raises(ModelError, match=r"m\.pt.*trained on a 72 x 36.*configured grid is 360 x 180"):
        load_model(p, (360, 180))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelError, match=r"bad\.pt.*not a readable") as err:
        load_model(bad)
    assert "weights_only=False" not in str(err.value) and "\n" not in str(err.value)
    m = load_model(p, (72, 36))
    assert m.genome.shape == (ARCH.n_params,) and m.control_hz == 20.0


def test_a_model_of_another_grid_is_refused_wherever_a_planner_is_built(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main
    from companion.config import ConfigError, load_service_config
    from companion.planning import ParamError, make_planner

    small = _model(tmp_path / "small.pt", arch=GnnArch(n_theta=36, n_phi=18, pool_theta=9, pool_phi=9))
    with pytest.raises(ModelError, match=r"small\.pt.*trained on a 36 x 18.*configured grid is 72 x 36"):
        make_planner("gnn", model=str(small))
    assert isinstance(make_planner("gnn", model=str(small), grid="36x18"), GnnPlanner)
    with pytest.raises(ParamError, match=r"planner\.grid"):
        make_planner("gnn", model=str(small), grid="36by18")
    with pytest.raises(ParamError, match="gnn setting"):
        make_planner("apf", grid="36x18")
    assert main(["evaluate", "--planner", "gnn", "--model", str(small), "--scenario", "single-static"]) == 2
    assert "trained on a 36 x 18" in capsys.readouterr().err
    cfg = tmp_path / "svc.toml"
    cfg.write_text(f'[planner]\nname = "gnn"\nmodel = "{small}"\ngrid = "36x"\n')
    with pytest.raises(ConfigError, match=r"planner\.grid.*N_THETAxN_PHI"):
        load_service_config(cfg)


def test_harness_settings_that_would_change_a_trained_network_are_refused(tmp_path: Path) -> None:
    from companion.eval.evaluate import evaluate

    model = str(_model(tmp_path / "m.pt"))
    with pytest.raises(ValueError, match="below the gnn model's control rate 20 Hz"):
        evaluate("gnn", "single-static", model=model, harness=HarnessConfig(planner_hz=7.0))
    with pytest.raises(ValueError, match="setpoint-mode velocity is for the APF planners"):
        evaluate("gnn", "single-static", model=model, harness=HarnessConfig(setpoint_mode="velocity"))
    with pytest.warns(UserWarning, match="trained for ardrone2-indoor on ardrone2-outdoor"):
        evaluate("gnn", "single-static", model=model,
                 harness=HarnessConfig(airframe="ardrone2-outdoor", max_time_s=0.5))


def test_one_network_code_for_one_member_and_a_population() -> None:
    g = torch.Generator().manual_seed(1)
    genomes = init_genomes(ARCH, 5, g)
    imgs = torch.rand((5, 3, ARCH.history, ARCH.pool_phi, ARCH.pool_theta), generator=g)
    ex = torch.rand((5, 3, 9), generator=g) * 2 - 1
    out = forward(ARCH, genomes, imgs, ex)
    assert out.shape == (5, 3, 3) and float(out.abs().max()) <= 1.0
    for i in range(5):
        for e in range(3):
            one = forward(ARCH, genomes[i:i + 1], imgs[i:i + 1, e:e + 1], ex[i:i + 1, e:e + 1])
            assert torch.allclose(one[0, 0], out[i, e], atol=1e-6)


def test_planner_outputs_bounded_rates_and_holds_between_network_ticks(tmp_path: Path) -> None:
    planner = GnnPlanner(load_model(_model(tmp_path / "m.pt")))
    af = planner.airframe
    obs = Obstacles.build([[1.0, 0.0, 1.0]], 0.3)
    goal = np.array([5.0, 0.0, 1.0])
    a = planner.plan(VehicleState.at([0, 0, 1], t_s=0.0), obs, goal)
    b = planner.plan(VehicleState.at([0.01, 0, 1], t_s=0.02), obs, goal)      # within the 50 ms network period
    c = planner.plan(VehicleState.at([0.02, 0, 1], t_s=0.05), obs, goal)
    assert b is a and c is not a
    assert a.rates_rad_s is not None and np.all(np.abs(a.rates_rad_s[:2]) <= af.max_body_rate_rad_s)
    assert abs(a.climb_mps) <= af.max_vz_mps and planner.last_intrusion > 0     # the obstacle is in the zone
    with pytest.raises(Exception, match="non-finite"):
        planner.plan(VehicleState.at([math.nan, 0, 1], t_s=1.0), obs, goal)
    # points (the service's input) and cylinders (the harness's) see the same kind of thing
    pts = np.array([[1.0, 0.0, 1.0], [1.0, 0.1, 1.2]])
    planner.reset()
    d = planner.plan(VehicleState.at([0, 0, 1]), Obstacles(points_m=pts), goal)
    assert d.rates_rad_s is not None and planner.last_intrusion > 0


def test_a_constant_climb_output_flies_the_airframes_scaled_climb_rate(tmp_path: Path) -> None:
    """All weights zero but the last bias: the network says 'climb at half the airframe's max vz'."""
    genome = torch.zeros(ARCH.n_params)
    start = sum(math.prod(shape) for name, shape, _ in ARCH.layout() if name != "fc2_b")
    genome[start + 2] = math.atanh(0.5)
    path = tmp_path / "climb.pt"
    GnnModel(ARCH, genome, {}, 20.0, "ardrone2-indoor", {}).save(path)
    res = fly(load_scenario("single-static"), GnnPlanner(load_model(path)), HarnessConfig(max_time_s=3.0))
    z, t = res.pos_m[:, 2], res.t_s
    late = t >= 1.5
    vz = np.polyfit(t[late], z[late], 1)[0]
    assert vz == pytest.approx(0.5 * load_airframe("ardrone2-indoor").max_vz_mps, rel=0.1)
    assert np.ptp(res.pos_m[:, :2], axis=0).max() < 0.05              # zero rate outputs: no drift sideways


def test_harness_flies_attitude_rate_planners(tmp_path: Path) -> None:
    res = fly(load_scenario("single-static"), GnnPlanner(load_model(_model(tmp_path / "m.pt"))),
              HarnessConfig(max_time_s=5.0))
    assert len(res.t_s) > 10 and np.all(np.isfinite(res.pos_m))
    assert res.metrics.reached_goal or res.metrics.collided or res.t_s[-1] >= 4.99
    assert np.ptp(res.pos_m, axis=0).max() > 0.01                    # it flew the rate commands


@pytest.mark.parametrize("autopilot,mode", [(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD), (M.MAV_AUTOPILOT_ARDUPILOTMEGA, 4)])
def test_service_sends_attitude_rate_setpoints(tmp_path: Path, autopilot: int, mode: int) -> None:
    model = _model(tmp_path / "m.pt")
    rig = Rig(_cfg(tmp_path, **{"[planner]\nname": '"gnn"', "model": f'"{model}"'}))
    rig.heartbeat(custom_mode=mode, autopilot=autopilot)
    for _ in range(6):
        rig.step(dt_s=0.05, scan=EMPTY)
    sent = rig.link.sent_of("SET_ATTITUDE_TARGET")
    # one per tick at the tick rate once the range stream is live (the first tick has no scan yet)
    assert len(sent) >= 5 and len({m.time_boot_ms for m in sent}) == len(sent)
    m = sent[-1]
    assert m.type_mask == 128                                   # attitude ignored: body rates + thrust
    assert m.time_boot_ms == rig.ms and 0.0 < m.thrust < 1.0
    sp = rig.svc.prev
    assert sp is not None and sp.rates_rad_s is not None
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx(
        (sp.rates_rad_s[0], -sp.rates_rad_s[1], -sp.rates_rad_s[2]), abs=1e-6)   # FLU -> FRD
    hover = rig.svc.planner.thrust_fraction(0.0, 0.0, 0.0, 0.0)
    assert hover == pytest.approx(0.42 * 9.80665 / 6.2, rel=1e-6)
    rig.svc.flightlog.close()
    n, bad = replay(tmp_path / "flight.jsonl")          # the logged points let replay rerun the network
    assert n >= 3 and bad == 0


def test_gnn_bench_reports_both_figures_against_their_targets() -> None:
    from companion.learning.bench import TARGETS, bench_gnn, format_gnn_bench

    data = bench_gnn(members=8, n_worlds=1, seconds=0.5, pybullet_steps=5)
    v, p = data["training"]["vectorised"], data["training"]["pybullet_one_member"]
    assert v["member_steps"] == 8 * 10 and v["device"] == "cpu"              # 8 members x 10 ticks at 20 Hz
    assert p["member_steps"] == 5 and p["member_steps_per_s"] > 0
    assert data["training"]["speed_up"] == pytest.approx(v["member_steps_per_s"] / p["member_steps_per_s"])
    for grid in ("72x36", "360x180"):
        r = data["inference"][grid]
        assert 0 < r["p50_ms"] <= r["p99_ms"]
    assert set(data["checks"]) == set(TARGETS)
    text = format_gnn_bench(data)
    assert "target >= 50x" in text and "target <= 2 ms" in text


def test_a_gnn_log_cut_mid_flight_replays_to_the_bit_from_its_first_logged_state(tmp_path: Path,
                                                                                  capsys: pytest.CaptureFixture[str]
                                                                                  ) -> None:
    model = _model(tmp_path / "m.pt")
    rig = Rig(_cfg(tmp_path, **{"[planner]\nname": '"gnn"', "model": f'"{model}"'}))
    rig.heartbeat()
    for i in range(150):                                  # 3 s at 50 Hz, an obstacle closing in and moving round
        k = (i // 5) % 72
        ring = [4001] * 72
        ring[k:k + 8] = [30 + (i * 7) % 50] * len(ring[k:k + 8])          # 0.3-0.8 m: inside the zone
        rig.step(dt_s=0.02, scan=ring)
    rig.svc.flightlog.close()
    path = tmp_path / "flight.jsonl"
    lines = path.read_text().splitlines()
    n, bad = replay(path)
    assert bad == 0 and n >= 140
    # as if rotation had started the file 1.3 s into the flight: no memory to start from
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[65:]) + "\n")
    n, bad = replay(cut)
    assert bad == 0 and 0 < n < len(lines) - 65                 # replayed from the next snapshot on, exactly
    assert "before the first logged planner state skipped" in capsys.readouterr().err


def test_one_policy_step_for_a_batch_and_for_the_vehicles_still_flying() -> None:
    """The planner, the simulator and the bench share policy_step: perceiving a subset of rows
    gives those rows the batch's answer, and the rows left out act on their last image."""
    from companion.perception.dvz import DvzParams
    from companion.planning.gnn import Policy, policy_step

    g = torch.Generator().manual_seed(3)
    policy = Policy(ARCH, DvzParams(), load_airframe())
    genomes = init_genomes(ARCH, 2, g)
    b = 6                                                    # 2 members x 3 worlds
    dirs = policy.grid.directions(torch.float32)
    pos = torch.rand((b, 3), generator=g) * 2 + torch.tensor([0.0, 0.0, 0.5])
    vel, goal = torch.randn((b, 3), generator=g), torch.rand((b, 3), generator=g) * 5
    att = torch.randn((b, 3), generator=g) * 0.2
    ranges = torch.rand((b, ARCH.n_phi * ARCH.n_theta), generator=g) * 3 + 0.2
    first = policy_step(policy, genomes, None, ranges, dirs, pos[:, 2], pos, vel, att, goal)
    assert first.hist.shape == (b, ARCH.history, ARCH.pool_phi, ARCH.pool_theta)
    assert bool((first.out.abs() <= 1).all()) and first.intrusion.shape == (b,)
    full = policy_step(policy, genomes, first.hist, ranges.flip(0), dirs, pos[:, 2], pos, vel, att, goal)
    rows = torch.tensor([0, 2, 5])
    part = policy_step(policy, genomes, first.hist, ranges.flip(0)[rows], dirs, pos[rows, 2], pos, vel, att, goal,
                       rows)
    # the rows perceived get the batch's answer up to float32 rounding: a CPU kernel may sum a batch of 3
    # in another order than one of 6 (seen with AVX-512 builds), so equal to the bit is not promised
    close = {"rtol": 1e-5, "atol": 1e-6}
    assert torch.allclose(part.hist[rows], full.hist[rows], **close)
    assert torch.allclose(part.intrusion, full.intrusion[rows], **close)
    rest = torch.tensor([1, 3, 4])
    assert torch.equal(part.hist[rest, -1], first.hist[rest, -1])     # not perceived: the last image again
    assert torch.allclose(part.out[rows], full.out[rows], **close)
    assert not torch.equal(part.out[rest], full.out[rest])            # and the network acted on it
    rates, climb = policy.command(full.out)
    assert torch.equal(rates, full.out[:, :2] * policy.airframe.max_body_rate_rad_s)
    assert torch.equal(climb, full.out[:, 2] * policy.airframe.max_vz_mps)


def test_the_grid_text_is_parsed_without_torch() -> None:
    import subprocess
    import sys

    code = ("import sys; from companion.perception.dvz_grid import parse_grid; "
            "assert parse_grid('360X180') == (360, 180); assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])
    from companion.perception.dvz import DvzGrid

    assert DvzGrid.parse("72x36") == DvzGrid(72, 36)
    for bad in ("72", "3x36", "72x1", "axb"):
        with pytest.raises(ValueError, match="DVZ grid"):
            DvzGrid.parse(bad)
