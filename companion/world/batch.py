"""Randomised training worlds: start, goal, and static and moving spheres, boxes and poles between them.

Each world has a start and a goal at flying height some metres apart in a random direction, a share
of its obstacles near the straight line between them (so a member that ignores them collides) and
the rest scattered in a corridor around it; some move towards the line (head-on or crossing).
Nothing starts within `clear_m` of the start or the goal. Drawn from a torch.Generator: the same seed
gives the same worlds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from companion.world.raycast_torch import BOX, NONE, SPHERE, Shapes, surface_distance

Tensor = torch.Tensor


@dataclass(frozen=True, slots=True)
class WorldConfig:
    n_obstacles: int = 8
    on_line_fraction: float = 0.4
    moving_fraction: float = 0.25
    min_goal_m: float = 4.0
    max_goal_m: float = 10.0
    min_alt_m: float = 0.8
    max_alt_m: float = 1.5
    half_width_m: float = 3.0
    clear_m: float = 1.0
    min_speed_mps: float = 0.2
    max_speed_mps: float = 0.6

    def validate(self) -> WorldConfig:
        for name in ("on_line_fraction", "moving_fraction"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"worlds.{name}={v!r} must lie in [0, 1]")
        if not isinstance(self.n_obstacles, int) or self.n_obstacles < 0:
            raise ValueError(f"worlds.n_obstacles={self.n_obstacles!r} must be an integer >= 0")
        pairs = (("min_goal_m", "max_goal_m"), ("min_alt_m", "max_alt_m"), ("min_speed_mps", "max_speed_mps"))
        for lo, hi in pairs:
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and 0 <= a <= b):
                raise ValueError(f"worlds.{lo}={a!r} and worlds.{hi}={b!r} need 0 <= {lo} <= {hi}")
        if not self.min_alt_m > 0.3:
            raise ValueError("worlds.min_alt_m must be > 0.3 m (clear of the ground)")
        for name, top in (("max_goal_m", 100.0), ("max_alt_m", 20.0), ("max_speed_mps", 10.0)):
            if getattr(self, name) > top:
                raise ValueError(f"worlds.{name}={getattr(self, name)!r} must be <= {top:g} (the training "
                                 f"worlds are a few metres across; the DVZ reaches a few metres)")
        for name in ("half_width_m", "clear_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 50):
                raise ValueError(f"worlds.{name}={v!r} must be a finite number in [0, 50] m")
        return self


@dataclass(frozen=True, slots=True)
class Worlds:
    shapes: Shapes
    start: Tensor    # (E, 3)
    goal: Tensor     # (E, 3)

    def to(self, device: torch.device | str) -> Worlds:
        """The same worlds on `device` (sampled on the CPU, so every device flies the same ones)."""
        return Worlds(self.shapes.to(device), self.start.to(device), self.goal.to(device))


def _u(gen: torch.Generator, shape: tuple[int, ...], lo: float, hi: float) -> Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=gen, dtype=torch.float64)


def sample_worlds(n: int, cfg: WorldConfig, gen: torch.Generator, dtype: torch.dtype = torch.float32) -> Worlds:
    """n worlds with cfg.n_obstacles slots each (slots too close to the start or goal are left empty)."""
    k = cfg.n_obstacles
    heading = _u(gen, (n,), -math.pi, math.pi)
    dist = _u(gen, (n,), cfg.min_goal_m, cfg.max_goal_m)
    start = torch.stack([torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64),
                         _u(gen, (n,), cfg.min_alt_m, cfg.max_alt_m)], dim=-1)
    goal = torch.stack([dist * torch.cos(heading), dist * torch.sin(heading),
                        _u(gen, (n,), cfg.min_alt_m, cfg.max_alt_m)], dim=-1)
    along = (goal - start)[:, :2] / dist[:, None]                         # (n, 2) unit
    across = torch.stack([-along[:, 1], along[:, 0]], dim=-1)
    on_line = torch.rand((n, k), generator=gen, dtype=torch.float64) < cfg.on_line_fraction
    s = torch.where(on_line, _u(gen, (n, k), 0.25, 0.75), _u(gen, (n, k), 0.1, 0.9))
    lat = torch.where(on_line, _u(gen, (n, k), -0.4, 0.4), _u(gen, (n, k), -cfg.half_width_m, cfg.half_width_m))
    xy = start[:, None, :2] + s[..., None] * (goal - start)[:, None, :2] + lat[..., None] * across[:, None, :]
    kind = torch.randint(0, 3, (n, k), generator=gen)
    r = _u(gen, (n, k), 0.1, 0.5)
    line_z = start[:, None, 2] + s * (goal - start)[:, None, 2]
    sphere_z = line_z + _u(gen, (n, k), -0.3, 0.3)
    box_hz = _u(gen, (n, k), 0.6, 1.5)
    hx, hy = _u(gen, (n, k), 0.1, 0.4), _u(gen, (n, k), 0.1, 0.4)
    pole_r = _u(gen, (n, k), 0.02, 0.4)
    z = torch.where(kind == SPHERE, sphere_z, torch.where(kind == BOX, box_hz, torch.full_like(r, 1.5)))
    half = torch.where((kind == SPHERE)[..., None], r[..., None].expand(n, k, 3),
                       torch.where((kind == BOX)[..., None], torch.stack([hx, hy, box_hz], dim=-1),
                                   torch.stack([pole_r, pole_r, torch.full_like(r, 1.5)], dim=-1)))
    centre = torch.cat([xy, z[..., None]], dim=-1)
    # movers: spheres heading down the line (head-on) when on it, else crossing towards it
    moving = torch.rand((n, k), generator=gen, dtype=torch.float64) < cfg.moving_fraction
    kind = torch.where(moving, torch.full_like(kind, SPHERE), kind)
    half = torch.where(moving[..., None], r[..., None].expand(n, k, 3), half)
    centre = torch.where(moving[..., None], torch.cat([xy, sphere_z[..., None]], dim=-1), centre)
    speed = _u(gen, (n, k), cfg.min_speed_mps, cfg.max_speed_mps)
    toward = torch.where(on_line[..., None], -along[:, None, :].expand(n, k, 2),
                         -torch.sign(lat)[..., None] * across[:, None, :])
    vel = torch.cat([toward * speed[..., None], torch.zeros((n, k, 1), dtype=torch.float64)], dim=-1)
    vel = torch.where(moving[..., None], vel, torch.zeros_like(vel))
    shapes = Shapes(kind, centre, half, vel)
    env = torch.arange(n)
    near = (surface_distance(start, env, shapes) < cfg.clear_m) | (surface_distance(goal, env, shapes) < cfg.clear_m)
    kind = torch.where(near, torch.full_like(kind, NONE), kind)
    return Worlds(Shapes(kind, centre.to(dtype), half.to(dtype), vel.to(dtype)), start.to(dtype), goal.to(dtype))
