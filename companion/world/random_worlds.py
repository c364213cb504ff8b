"""Seeded random worlds (design.md section 6, thesis "Evaluation"; the GNN's training worlds).

One generator, two samplers named for what they draw:
  `dense_obstacles` - the harness's random-dense scenario: a numpy Generator's draws, static boxes,
      spheres and poles scattered between start and goal (some low, to pass over in 3-D; some raised,
      to pass under), moving spheres crossing the path; an obstacle too near the start or goal is
      drawn again.
  `companion.world.batch.sample_worlds` - training's batches: a torch Generator's draws, vectorised
      over thousands of worlds; a slot too near the start or goal is left empty.
Both build every obstacle with the constructors below and test it against the start and goal with
`clearance_m`, so a world is one description (WorldObstacles) that becomes the numpy `World` or the
torch `Shapes.of`. This module is torch-free: the harness flies random-dense without the GNN extra.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.core.state import FloatArray
from companion.world.shapes import Motion, Shape, World, WorldObstacle

DEFAULTS: dict[str, float] = {
    "n_static": 8, "n_moving": 2, "half_width_m": 3.0, "clear_radius_m": 1.0,
    "min_size_m": 0.3, "max_size_m": 0.8, "low_fraction": 0.2, "raised_fraction": 0.2,
    "moving_speed_min_mps": 0.2, "moving_speed_max_mps": 0.5,
}
POLE_HALF_HEIGHT_M = 1.5      # poles stand 3 m tall on the ground in both samplers


def box(centre_m: tuple[Any, Any, Any], half_m: tuple[Any, Any, Any], name: str = "") -> WorldObstacle:
    """An axis-aligned box; standing on the ground when centre z equals half z."""
    return WorldObstacle(Shape.BOX, centre_m, half_m, name=name)


def sphere(centre_m: tuple[Any, Any, Any], radius_m: Any, motion: Motion | None = None,
           name: str = "") -> WorldObstacle:
    """A sphere, static unless given a motion."""
    return WorldObstacle(Shape.SPHERE, centre_m, (radius_m, radius_m, radius_m), motion or Motion(), name)


def pole(x_m: Any, y_m: Any, radius_m: Any, name: str = "") -> WorldObstacle:
    """A vertical cylinder standing on the ground."""
    h = POLE_HALF_HEIGHT_M
    return WorldObstacle(Shape.CYLINDER, (x_m, y_m, h), (radius_m, radius_m, h), name=name)


def clearance_m(obstacles: Sequence[WorldObstacle], start: FloatArray, goal: FloatArray) -> FloatArray:
    """Each obstacle's surface distance at t = 0 to the nearer of start and goal, (N,)."""
    if not obstacles:
        return np.zeros(0)
    w = World(list(obstacles))
    c = w.centres(0.0)
    out: FloatArray = np.minimum(w.surface_distance(start, c), w.surface_distance(goal, c))
    return out


def dense_obstacles(cfg: dict[str, Any], start: tuple[float, ...], goal: tuple[float, ...], seed: int,
                    where: str) -> list[WorldObstacle]:
    """The random-dense scenario's obstacles for one seed; the same (cfg, seed) always gives the same world.

    A bad cfg raises ValueError naming `where` (the scenario loader reports it as a ScenarioError)."""
    unknown = sorted(set(cfg) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; known: {sorted(DEFAULTS)}")
    c = {**DEFAULTS, **cfg}
    for key, val in c.items():
        if not isinstance(val, int | float) or val < 0:
            raise ValueError(f"{where}.{key} must be a number >= 0, got {val!r}")
    if c["min_size_m"] <= 0 or c["max_size_m"] < c["min_size_m"]:
        raise ValueError(f"{where}: need 0 < min_size_m <= max_size_m")
    rng = np.random.default_rng(seed)
    s = np.asarray(start)
    g = np.asarray(goal)
    y_lo, y_hi = min(s[1], g[1]) + c["clear_radius_m"], max(s[1], g[1]) - c["clear_radius_m"]
    alt = 0.5 * (s[2] + g[2])
    out: list[WorldObstacle] = []
    tries = 0
    while len(out) < int(c["n_static"]) and tries < 1000:
        tries += 1
        x = rng.uniform(-c["half_width_m"], c["half_width_m"])
        y = rng.uniform(y_lo, y_hi)
        size = rng.uniform(c["min_size_m"], c["max_size_m"], size=2)
        kind = rng.choice(["box", "sphere", "cylinder"])
        u = rng.uniform()
        if u < c["low_fraction"]:            # a wide low wall: over it in 3-D
            h = rng.uniform(0.4, 0.6)
            ob = box((x, y, h / 2), (size[0], size[1] / 2, h / 2), f"low{len(out)}")
        elif u < c["low_fraction"] + c["raised_fraction"]:  # raised slab: under it in 3-D
            bottom = rng.uniform(0.7, 0.85)
            h = rng.uniform(1.0, 2.0)
            ob = box((x, y, bottom + h / 2), (size[0], size[1] / 2, h / 2), f"raised{len(out)}")
        elif kind == "sphere":
            ob = sphere((x, y, alt + rng.uniform(-0.2, 0.2)), size[0] / 2, name=f"sphere{len(out)}")
        elif kind == "cylinder":
            ob = pole(x, y, size[0] / 2, f"pole{len(out)}")
        else:
            ob = box((x, y, 1.25), (size[0] / 2, size[1] / 2, 1.25), f"box{len(out)}")
        if clearance_m([ob], s, g)[0] > c["clear_radius_m"]:
            out.append(ob)
    for j in range(int(c["n_moving"])):
        r = rng.uniform(c["min_size_m"], c["max_size_m"]) / 2
        y = rng.uniform(y_lo + r, y_hi - r)  # it sweeps across x = 0: keep its surface clear of both ends
        x0 = rng.uniform(-c["half_width_m"], c["half_width_m"])
        span = rng.uniform(1.5, 2 * c["half_width_m"])
        speed = rng.uniform(c["moving_speed_min_mps"], c["moving_speed_max_mps"])
        motion = Motion(kind="pingpong", waypoints_m=((0.0, 0.0, 0.0), (span if x0 < 0 else -span, 0.0, 0.0)),
                        speed_mps=speed)
        out.append(sphere((x0, y, alt), r, motion, f"moving{j}"))
    return out
