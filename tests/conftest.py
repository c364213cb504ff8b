"""Shared fixtures: the package is imported from the checkout (installed editable in CI)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.state import Obstacles, VehicleState


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def random_case(rng: np.random.Generator, n: int) -> tuple[VehicleState, Obstacles, np.ndarray]:
    """A vehicle, n obstacles around it (some moving, some tall), and a goal, all seeded."""
    state = VehicleState.at(rng.uniform([-1, -1, 0.5], [1, 1, 2.0]), rng.uniform(-0.8, 0.8, 3))
    pos = rng.uniform([-6, -6, 0.0], [6, 6, 3.0], size=(n, 3))
    vel = np.where(rng.uniform(size=(n, 1)) < 0.5, rng.uniform(-0.7, 0.7, size=(n, 3)), 0.0)
    obstacles = Obstacles(pos, vel, rng.uniform(0.0, 0.6, n), rng.uniform(0.0, 1.5, n))
    goal = rng.uniform([-8, -8, 0.3], [8, 8, 3.0])
    return state, obstacles, goal
