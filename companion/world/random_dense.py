"""Seeded generator of dense random worlds (design.md section 6, thesis "Evaluation").

Static boxes, spheres and cylinders scattered between start and goal, some low (to be passed over in
3-D), some raised with room beneath (to be passed under), and moving spheres crossing the path.
Nothing is placed within `clear_radius_m` of the start or goal, so every seed starts collision-free.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.world.shapes import Motion, Shape, WorldObstacle

DEFAULTS: dict[str, float] = {
    "n_static": 8, "n_moving": 2, "half_width_m": 3.0, "clear_radius_m": 1.0,
    "min_size_m": 0.3, "max_size_m": 0.8, "low_fraction": 0.2, "raised_fraction": 0.2,
    "moving_speed_min_mps": 0.2, "moving_speed_max_mps": 0.5,
}


def generate(cfg: dict[str, Any], start: tuple[float, ...], goal: tuple[float, ...], seed: int,
             where: str) -> list[WorldObstacle]:
    """Obstacles for one seed; the same (cfg, seed) always gives the same world."""
    from companion.world.scenario import ScenarioError

    unknown = sorted(set(cfg) - set(DEFAULTS))
    if unknown:
        raise ScenarioError(f"{where}: unknown field(s) {unknown}; known: {sorted(DEFAULTS)}")
    c = {**DEFAULTS, **cfg}
    for key, val in c.items():
        if not isinstance(val, int | float) or val < 0:
            raise ScenarioError(f"{where}.{key} must be a number >= 0, got {val!r}")
    if c["min_size_m"] <= 0 or c["max_size_m"] < c["min_size_m"]:
        raise ScenarioError(f"{where}: need 0 < min_size_m <= max_size_m")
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
            ob = WorldObstacle(Shape.BOX, (x, y, h / 2), (size[0], size[1] / 2, h / 2), name=f"low{len(out)}")
        elif u < c["low_fraction"] + c["raised_fraction"]:  # raised slab: under it in 3-D
            bottom = rng.uniform(0.7, 0.85)
            h = rng.uniform(1.0, 2.0)
            ob = WorldObstacle(Shape.BOX, (x, y, bottom + h / 2), (size[0], size[1] / 2, h / 2),
                               name=f"raised{len(out)}")
        elif kind == "sphere":
            r = size[0] / 2
            ob = WorldObstacle(Shape.SPHERE, (x, y, alt + rng.uniform(-0.2, 0.2)), (r, r, r),
                               name=f"sphere{len(out)}")
        elif kind == "cylinder":
            r = size[0] / 2
            ob = WorldObstacle(Shape.CYLINDER, (x, y, 1.5), (r, r, 1.5), name=f"pole{len(out)}")
        else:
            ob = WorldObstacle(Shape.BOX, (x, y, 1.25), (size[0] / 2, size[1] / 2, 1.25), name=f"box{len(out)}")
        if _clear(ob, s, g, c["clear_radius_m"]):
            out.append(ob)
    for j in range(int(c["n_moving"])):
        r = rng.uniform(c["min_size_m"], c["max_size_m"]) / 2
        y = rng.uniform(y_lo + r, y_hi - r)  # it sweeps across x = 0: keep its surface clear of both ends
        x0 = rng.uniform(-c["half_width_m"], c["half_width_m"])
        span = rng.uniform(1.5, 2 * c["half_width_m"])
        speed = rng.uniform(c["moving_speed_min_mps"], c["moving_speed_max_mps"])
        motion = Motion(kind="pingpong", waypoints_m=((0.0, 0.0, 0.0), (span if x0 < 0 else -span, 0.0, 0.0)),
                        speed_mps=speed)
        out.append(WorldObstacle(Shape.SPHERE, (x0, y, alt), (r, r, r), motion, name=f"moving{j}"))
    return out


def _clear(ob: WorldObstacle, start: np.ndarray, goal: np.ndarray, radius: float) -> bool:
    from companion.world.shapes import World

    w = World([ob])
    c = w.centres(0.0)
    return bool(w.surface_distance(start, c)[0] > radius and w.surface_distance(goal, c)[0] > radius)
