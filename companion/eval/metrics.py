"""Evaluation metrics (design.md section 7, thesis "Evaluation Metrics"), sampled at the physics rate.

curvature:  C_t = 1/2 | 1/2 x_{t-1} - x_t + 1/2 x_{t+1} |, averaged over the path (mean curvature);
rotor curvature: the same on each rotor's speed squared, max over t, one value per rotor (SITL only);
closest approach: vehicle centre to the nearest obstacle surface; path time if the goal is reached
(within the tolerance), lifetime if the vehicle collides; path length; planner compute time per tick.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from companion.core.state import FloatArray


def curvature_series(x: FloatArray) -> FloatArray:
    """C_t for t = 1 .. T-2 of a (T, D) sampled path (or (T,) signal); empty if T < 3."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] < 3:
        return np.zeros(0)
    second = 0.5 * x[:-2] - x[1:-1] + 0.5 * x[2:]
    out: FloatArray = 0.5 * np.linalg.norm(second, axis=1)
    return out


def mean_curvature(x: FloatArray) -> float:
    c = curvature_series(x)
    return float(c.mean()) if c.size else 0.0


def rotor_curvature(rotor_speed: FloatArray) -> list[float]:
    """Per rotor, the maximum over t of C_t on the rotor speed squared; rotor_speed is (T, n_rotors)."""
    w2 = np.asarray(rotor_speed, dtype=np.float64) ** 2
    return [float(curvature_series(w2[:, j]).max(initial=0.0)) for j in range(w2.shape[1])]


def path_length(x: FloatArray) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum()) if len(x) > 1 else 0.0


@dataclass(frozen=True, slots=True)
class Metrics:
    reached_goal: bool
    collided: bool
    path_time_s: float | None
    lifetime_s: float | None
    closest_approach_m: float | None
    mean_curvature: float
    path_length_m: float
    compute_us_mean: float | None
    compute_us_p99: float | None
    rotor_curvature: list[float] | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def compute_metrics(t_s: FloatArray, pos_m: FloatArray, clearance_m: FloatArray, *, reached: bool,
                    collided: bool, compute_us: FloatArray, rotor_speed: FloatArray | None = None
                    ) -> Metrics:
    """Metrics of one flight. t_s (T,), pos_m (T, 3), clearance_m (T,) centre-to-nearest-surface
    distance (inf with no obstacle), compute_us (K,) planner time per tick, rotor_speed (T, 4)."""
    t_end = float(t_s[-1]) if len(t_s) else 0.0
    finite = clearance_m[np.isfinite(clearance_m)]
    cu = np.asarray(compute_us, dtype=np.float64)
    return Metrics(
        reached_goal=bool(reached),
        collided=bool(collided),
        path_time_s=t_end if reached else None,
        lifetime_s=t_end if collided else None,
        closest_approach_m=float(finite.min()) if finite.size else None,
        mean_curvature=mean_curvature(pos_m),
        path_length_m=path_length(pos_m),
        compute_us_mean=float(cu.mean()) if cu.size else None,
        compute_us_p99=float(np.percentile(cu, 99)) if cu.size else None,
        rotor_curvature=None if rotor_speed is None else rotor_curvature(rotor_speed),
    )
