"""Shared fixtures, and each test's tier: the package is imported from the checkout (installed editable in CI).

Tiers (pytest -m unit|integration|sitl|quality): a test marked slow is sitl (bridge and service processes,
MAVLink clients, training); any other takes its file's tier from TIERS, unit where the file is not listed.
`pytest -m unit` is the quick loop; CI runs every tier.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.state import Obstacles, VehicleState

_QUALITY = ("test_quality.py", "test_layers.py", "test_packaging.py", "test_deploy.py")
_SITL = ("test_autopilot_profile.py", "test_autopilot_profile_sitl.py", "test_bridge_cli.py", "test_bridge_face.py",
         "test_bridge_fleet.py", "test_bridge_gcs.py", "test_bridge_mavlink.py", "test_bridge_mavsdk.py",
         "test_bridge_physics.py", "test_bridge_ports.py", "test_bridge_zenoh.py", "test_cli.py", "test_fleet.py",
         "test_fleet_service.py", "test_launch.py", "test_service_bridge.py", "test_signing.py",
         "test_signing_streams.py", "test_sitl.py", "test_sitl_workdir.py", "test_spin.py", "test_wall_shares.py")
_INTEGRATION = ("test_autopilot_conventions.py", "test_bridge_rays.py", "test_compare.py", "test_defaults.py",
                "test_fleet_lockstep.py", "test_fuzz.py", "test_gnn.py", "test_gnn_model.py", "test_harness.py",
                "test_improved_cone.py", "test_learning_dynamics.py", "test_link.py", "test_link_sensors.py",
                "test_metrics.py", "test_one_guidance.py", "test_peers.py", "test_preflight.py", "test_raycast.py",
                "test_service.py", "test_telemetry.py", "test_train.py", "test_why_slower.py")
TIERS = {**dict.fromkeys(_QUALITY, "quality"), **dict.fromkeys(_SITL, "sitl"),
         **dict.fromkeys(_INTEGRATION, "integration")}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        tier = "sitl" if item.get_closest_marker("slow") else TIERS.get(item.path.name, "unit")
        item.add_marker(getattr(pytest.mark, tier))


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
