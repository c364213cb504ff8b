"""The vectorised training simulator: every member of the population flies every world at once.

B = M members x E worlds vehicles advance together (row b = m E + e). Each control tick: analytic
ray casts (broad phase by the DVZ's extent), the DVZ and its intrusion, the members' networks on
their last `history` images, then `substeps` physics steps of the bridge's reduced closed loop
(`companion.vehicle.batched`), moving obstacles moved, collisions against the true shapes and the
ground. A member's episode in a world ends at the goal, at a collision, or at episode_s (<= 120 s).

Fitness (thesis "GA Composition"): f = -(integral of t e(t)^2 dt + w_I sum_t I_t), summed over the
member's worlds. A collision is the limit where the thesis's intrusion diverges (d -> 0): it is charged
once as `collision_intrusion`; after it the vehicle stays where it hit and both terms keep accruing to
the end of the episode (so crashing early is never cheaper than flying on); at the goal they stop.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

from companion.core.fields import Checked, bounded
from companion.planning.gnn import Perceive, Policy, perceive, policy_step
from companion.vehicle.batched import RateState, step, thrust_for
from companion.world.batch import Worlds
from companion.world.raycast_torch import cast, surface_distance

Tensor = torch.Tensor


@dataclass(frozen=True, slots=True)
class SimConfig(Checked):
    WHERE = "sim"

    control_hz: float = bounded(20.0, 0, 240, unit="Hz", lo_open=True)
    substeps: int = bounded(6, 1, 1000)  # physics steps per control tick (120 Hz at 20 Hz)
    episode_s: float = bounded(120.0, 0, 120, unit="s", lo_open=True)   # the thesis's cap
    goal_tolerance_m: float = bounded(0.3, 0, 2, unit="m", lo_open=True)
    intrusion_weight: float = bounded(1.0, 0, 1e12)
    # the thesis's intrusion diverges as an obstacle reaches the vehicle (d -> 0): a collision is that
    # limit, charged once as this much intrusion (0 would make crashing early as cheap as hovering)
    collision_intrusion: float = bounded(1.0e5, 0, 1e12)


@dataclass(frozen=True, slots=True)
class Rollout:
    """Per member: fitness (M,); per (member, world): arrived, collided (M, E) and time_s (M, E)."""

    fitness: Tensor
    arrived: Tensor
    collided: Tensor
    time_s: Tensor
    member_steps: int


@functools.cache
def _compiled_perceive() -> Perceive:
    fn: Perceive = torch.compile(perceive, dynamic=True)
    return fn


def rollout(policy: Policy, genomes: Tensor, worlds: Worlds, cfg: SimConfig, compiled: bool = False) -> Rollout:
    """Fly M genomes (M, L) in E worlds; everything in the genomes' dtype on the genomes' device.

    The worlds are moved to that device; the result's tensors stay there (callers `.cpu()` them).

    compiled: run the DVZ through `torch.compile` (one fused pass; needs a C++ compiler, costs a
    compile on first use; the training command turns it on).
    """
    see = _compiled_perceive() if compiled else perceive
    af = policy.airframe
    m, e = genomes.shape[0], worlds.start.shape[0]
    b = m * e
    dtype, dev = genomes.dtype, genomes.device
    worlds = worlds.to(dev)
    env = torch.arange(e, device=dev).repeat(m)
    goal = worlds.goal[env]
    s = RateState.hover(worlds.start[env].to(dtype), af)
    dirs = policy.grid.directions(dtype, dev)
    shapes0 = worlds.shapes
    dt_tick = 1.0 / cfg.control_hz
    dt = dt_tick / cfg.substeps
    n_ticks = math.ceil(cfg.episode_s * cfg.control_hz)
    radius = af.collision_radius_m
    hist: Tensor | None = None
    cost = torch.zeros(b, dtype=torch.float64, device=dev)
    arrived = torch.zeros(b, dtype=torch.bool, device=dev)
    collided = torch.zeros(b, dtype=torch.bool, device=dev)
    end_t = torch.full((b,), cfg.episode_s, dtype=torch.float64, device=dev)
    steps = 0
    t = 0.0
    intr = torch.zeros(b, dtype=dtype, device=dev)
    for _ in range(n_ticks):
        active = ~(arrived | collided)
        if not bool(active.any()):
            break
        shapes = shapes0.moved(t)
        # perception only for vehicles still flying: finished ones are frozen and keep their last image
        idx = torch.nonzero(active, as_tuple=True)[0]
        pos_a, vel_a, yaw_a = s.pos[idx], s.vel[idx], s.att[idx, 2]
        reach = policy.dvz.max_extent(torch.linalg.vector_norm(vel_a, dim=-1))
        ranges = cast(pos_a, yaw_a, env[idx], shapes, dirs, reach)
        tick = policy_step(policy, genomes, hist, ranges, dirs, pos_a[:, 2], s.pos, s.vel, s.att, goal, idx, see)
        hist = tick.hist                                                # pooled (B, history, h, w)
        intr = intr.clone()
        intr[idx] = tick.intrusion
        rate_cmd, climb = policy.command(tick.out)
        thrust = thrust_for(s, climb, af)
        err2 = ((s.pos - goal) ** 2).sum(-1).double()
        running = ~arrived
        cost += torch.where(running, (t + 0.5 * dt_tick) * err2 * dt_tick + cfg.intrusion_weight * intr.double(),
                            torch.zeros_like(cost))
        steps += int(active.sum())
        for _ in range(cfg.substeps):
            nxt = step(s, rate_cmd, thrust, af, dt)
            s = nxt.select(active, s)
            t += dt
            hit = (surface_distance(s.pos, env, shapes0.moved(t)).min(dim=1).values <= radius) \
                if shapes0.kind.shape[1] else torch.zeros(b, dtype=torch.bool, device=dev)
            hit = (hit | (s.pos[:, 2] <= radius)) & active
            home = (torch.linalg.vector_norm(s.pos - goal, dim=-1) <= cfg.goal_tolerance_m) & active & ~hit
            collided |= hit
            cost += torch.where(hit, cfg.intrusion_weight * cfg.collision_intrusion, 0.0).double()
            arrived |= home
            end_t = torch.where(hit | home, torch.full_like(end_t, t), end_t)
            active = active & ~(hit | home)
    if bool(collided.any()):
        # crashed vehicles stay put: their error (and, as a bound, their last intrusion) accrues to the end
        t_end = n_ticks * dt_tick
        ticks_left = max(t_end - t, 0.0) / dt_tick
        err2 = ((s.pos - goal) ** 2).sum(-1).double()
        tail = 0.5 * max(t_end ** 2 - t ** 2, 0.0) * err2 + cfg.intrusion_weight * intr.double() * ticks_left
        cost += torch.where(collided, tail, torch.zeros_like(cost))
    fitness = -cost.view(m, e).sum(dim=1)
    return Rollout(fitness, arrived.view(m, e), collided.view(m, e), end_t.view(m, e), steps)
