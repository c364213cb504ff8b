"""Training's random worlds: start, goal, and static and moving spheres, boxes and poles between them.

Each world has a start and a goal at flying height some metres apart in a random direction, a share
of its obstacles near the straight line between them (so a member that ignores them collides) and
the rest scattered in a corridor around it; some move towards the line (head-on or crossing).
Nothing starts within `clear_m` of the start or the goal. Drawn from a torch.Generator (vectorised
over the batch): the same seed gives the same worlds. The draws are this sampler's own; the obstacles
are built and cleared by the one generator's code (`companion.world.random_worlds`) and become tensors
through `Shapes.of`, so every training world is also a numpy `World` (`Worlds.obstacles`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from companion.core.fields import Checked, Rule, bounded
from companion.world.random_worlds import box, clearance_m, pole, sphere
from companion.world.raycast_torch import BOX, SPHERE, Shapes
from companion.world.shapes import Motion, WorldObstacle

Tensor = torch.Tensor


@dataclass(frozen=True, slots=True)
class WorldConfig(Checked):
    """The training worlds: a few metres across (the DVZ reaches a few metres), flown above 0.3 m (clear of the
    ground); each min at most its max."""

    WHERE = "worlds"
    RULES = (
        Rule("min_goal_m", lambda c: c.min_goal_m <= c.max_goal_m, "must be at most max_goal_m={max_goal_m!r}"),
        Rule("min_alt_m", lambda c: c.min_alt_m <= c.max_alt_m, "must be at most max_alt_m={max_alt_m!r}"),
        Rule("min_speed_mps", lambda c: c.min_speed_mps <= c.max_speed_mps,
             "must be at most max_speed_mps={max_speed_mps!r}"),
    )

    n_obstacles: int = bounded(8, 0, 10_000)
    on_line_fraction: float = bounded(0.4, 0, 1)
    moving_fraction: float = bounded(0.25, 0, 1)
    min_goal_m: float = bounded(4.0, 0, math.inf, unit="m")
    max_goal_m: float = bounded(10.0, 0, 100, unit="m")
    min_alt_m: float = bounded(0.8, 0.3, math.inf, unit="m", lo_open=True)
    max_alt_m: float = bounded(1.5, 0, 20, unit="m")
    half_width_m: float = bounded(3.0, 0, 50, unit="m")
    clear_m: float = bounded(1.0, 0, 50, unit="m")
    min_speed_mps: float = bounded(0.2, 0, math.inf, unit="m/s")
    max_speed_mps: float = bounded(0.6, 0, 10, unit="m/s")


@dataclass(frozen=True, slots=True)
class Worlds:
    shapes: Shapes
    start: Tensor    # (E, 3)
    goal: Tensor     # (E, 3)

    def to(self, device: torch.device | str) -> Worlds:
        """The same worlds on `device` (sampled on the CPU, so every device flies the same ones)."""
        return Worlds(self.shapes.to(device), self.start.to(device), self.goal.to(device))

    def obstacles(self, e: int) -> list[WorldObstacle]:
        """World e's obstacles as the numpy `World`'s description (for the harness or the bridge)."""
        return self.shapes.obstacles(e)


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
    # movers: spheres heading down the line (head-on) when on it, else crossing towards it
    moving = torch.rand((n, k), generator=gen, dtype=torch.float64) < cfg.moving_fraction
    speed = _u(gen, (n, k), cfg.min_speed_mps, cfg.max_speed_mps)
    toward = torch.where(on_line[..., None], -along[:, None, :].expand(n, k, 2),
                         -torch.sign(lat)[..., None] * across[:, None, :])
    vel = torch.cat([toward * speed[..., None], torch.zeros((n, k, 1), dtype=torch.float64)], dim=-1)
    draws = [d.tolist() for d in (kind, xy, r, sphere_z, box_hz, hx, hy, pole_r, moving, vel)]
    start_np, goal_np = start.numpy(), goal.numpy()
    worlds = []
    for e in range(n):
        slots = [_obstacle(*(d[e][j] for d in draws)) for j in range(k)]
        near = clearance_m(slots, start_np[e], goal_np[e]) < cfg.clear_m
        worlds.append([ob for ob, drop in zip(slots, near, strict=True) if not drop])
    return Worlds(Shapes.of(worlds, k, dtype), start.to(dtype), goal.to(dtype))


def _obstacle(kind: int, xy: list[float], r: float, sphere_z: float, box_hz: float, hx: float, hy: float,
              pole_r: float, moving: bool, vel: list[float]) -> WorldObstacle:
    """One slot's obstacle from its draws: a mover is a sphere on the line's height whatever its kind."""
    x, y = xy
    if moving:
        return sphere((x, y, sphere_z), r, Motion(kind="linear", vel_mps=(vel[0], vel[1], vel[2])))
    if kind == SPHERE:
        return sphere((x, y, sphere_z), r)
    if kind == BOX:
        return box((x, y, box_hz), (hx, hy, box_hz))
    return pole(x, y, pole_r)
