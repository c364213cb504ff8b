"""The planner contract: a plain object that turns (state, obstacles, goal, previous setpoint) into a setpoint."""

from __future__ import annotations

from typing import Protocol

from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState


class Planner(Protocol):
    """Any planner the harness and the service can run. Pure: the same inputs give the same output."""

    @property
    def name(self) -> str: ...

    def plan(self, state: VehicleState, obstacles: Obstacles, goal_m: FloatArray,
             prev: Setpoint | None = None) -> Setpoint: ...
