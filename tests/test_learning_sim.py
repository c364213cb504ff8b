"""The training simulator's episodes and fitness: the thesis's terms, collisions, arrivals."""

from __future__ import annotations

import math

import pytest
import torch

from companion.learning.sim import SimConfig, rollout
from companion.perception.dvz import DvzParams
from companion.planning.gnn import GnnArch, Policy
from companion.vehicle.airframe import load_airframe
from companion.world.batch import WorldConfig, Worlds, sample_worlds
from companion.world.raycast_torch import NONE, SPHERE, Shapes

ARCH = GnnArch()
POLICY = Policy(ARCH, DvzParams(), load_airframe())


def _world(kind: int, centre: tuple[float, float, float], r: float, vel: tuple[float, float, float]) -> Worlds:
    return Worlds(Shapes(torch.tensor([[kind]]), torch.tensor([[centre]]), torch.full((1, 1, 3), r),
                         torch.tensor([[vel]])), torch.tensor([[0.0, 0.0, 1.2]]), torch.tensor([[6.0, 0.0, 1.2]]))


def test_hovering_in_an_empty_world_costs_the_error_integral() -> None:
    """A zero genome commands zero rates and zero climb: it hovers, f = -(e^2 T^2 / 2) with e = 6 m."""
    cfg = SimConfig(episode_s=5.0)
    r = rollout(POLICY, torch.zeros(1, ARCH.n_params), _world(NONE, (0, 0, 0), 0.1, (0, 0, 0)), cfg)
    assert not bool(r.collided.any()) and not bool(r.arrived.any())
    assert float(r.fitness[0]) == pytest.approx(-36.0 * 5.0 ** 2 / 2, rel=0.01)
    assert r.member_steps == 5 * 20


def test_a_collision_ends_the_episode_and_costs_more_than_hovering() -> None:
    cfg = SimConfig(episode_s=5.0)
    mover = _world(SPHERE, (2.0, 0.0, 1.2), 0.3, (-1.0, 0.0, 0.0))       # head-on at 1 m/s
    r = rollout(POLICY, torch.zeros(1, ARCH.n_params), mover, cfg)
    assert bool(r.collided[0, 0]) and 1.0 < float(r.time_s[0, 0]) < 2.0
    assert r.member_steps < 5 * 20                                         # no steps after the crash
    hover = -36.0 * 5.0 ** 2 / 2
    assert float(r.fitness[0]) < hover - cfg.collision_intrusion * 0.99


def test_worlds_are_seeded_and_keep_start_and_goal_clear() -> None:
    cfg = WorldConfig()
    a = sample_worlds(16, cfg, torch.Generator().manual_seed(4))
    b = sample_worlds(16, cfg, torch.Generator().manual_seed(4))
    assert torch.equal(a.shapes.centre, b.shapes.centre) and torch.equal(a.goal, b.goal)
    from companion.world.raycast_torch import surface_distance
    env = torch.arange(16)
    assert float(surface_distance(a.start, env, a.shapes).min()) >= cfg.clear_m
    assert float(surface_distance(a.goal, env, a.shapes).min()) >= cfg.clear_m
    dist = torch.linalg.vector_norm((a.goal - a.start)[:, :2], dim=1)
    assert float(dist.min()) >= cfg.min_goal_m - 1e-5 and float(dist.max()) <= cfg.max_goal_m + 1e-5
    assert bool((a.shapes.vel.abs().sum(-1) > 0).any())                  # some obstacles move
    assert math.isfinite(float(a.shapes.bound_m[a.shapes.kind != NONE].max()))
