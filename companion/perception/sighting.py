"""How a scan saw its clusters (`Sighting`): per obstacle the returns on it, the range of the nearest and the
widest one's footprint, from which the tracker tells a whole view from a partial one (Tracker.update)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.state import FloatArray


@dataclass(frozen=True, slots=True)
class Sighting:
    """How a scan saw its obstacles, for telling a whole view from a partial one (Tracker.update): the
    sensor's position (3,), its minimum range (nothing nearer is seen), and per obstacle (M,) the returns
    on it, the range of its nearest one, and the widest return's half-width (its share of the radius)."""

    origin_m: FloatArray
    blind_m: float
    beams: NDArray[np.intp]
    near_m: FloatArray
    foot_m: FloatArray


def sighting(points: FloatArray, starts: NDArray[np.intp], origin_m: FloatArray, blind_m: float,
             footprint_m: FloatArray | None = None) -> Sighting:
    """The Sighting of a scan's clusters: points (K, 3) in runs from `starts` (cluster_runs), seen from
    origin_m by a sensor that sees nothing nearer than blind_m, each return footprint_m (K,) wide on either
    side (cluster's). Vectorised over the runs."""
    rel = points[:, :2] - origin_m[:2]
    rng = np.sqrt(np.add.reduce(rel * rel, axis=1))
    if not len(starts):
        return Sighting(origin_m, blind_m, np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros(0))
    beams = np.empty(len(starts), dtype=np.intp)
    beams[:-1] = starts[1:] - starts[:-1]
    beams[-1] = len(points) - starts[-1]
    foot = np.zeros(len(starts)) if footprint_m is None else np.maximum.reduceat(footprint_m, starts)
    return Sighting(origin_m, blind_m, beams, np.minimum.reduceat(rng, starts), foot)
