"""Airframe presets (data files in companion/vehicle/airframes/): mass, geometry, firmware limits, gains."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from companion.core.tomlio import read_toml

GRAVITY_MPS2 = 9.80665


class AirframeError(ValueError):
    """An airframe file is unknown or has a bad field; the message names it."""


@dataclass(frozen=True, slots=True)
class Airframe:
    name: str
    mass_kg: float
    arm_m: float
    inertia_kgm2: tuple[float, float, float]
    max_thrust_per_motor_n: float
    yaw_torque_per_thrust_m: float
    motor_time_constant_s: float
    max_rotor_speed_rad_s: float
    linear_drag_per_s: float
    collision_radius_m: float
    max_tilt_rad: float
    max_vz_mps: float
    max_yaw_rate_rad_s: float
    max_body_rate_rad_s: float
    pos_gain_per_s: float
    vel_gain_per_s: float
    vel_integral_per_s2: float
    attitude_time_constant_s: float
    alt_gain_per_s: float
    vz_gain_per_s: float
    max_speed_mps: float
    cruise_speed_mps: float      # the service's default cruise speed (companion.planning.cruise)

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.max_thrust_per_motor_n

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_n / (self.mass_kg * GRAVITY_MPS2)

    @property
    def hover_thrust(self) -> float:
        """Collective thrust that hovers, as a fraction of the maximum (PX4's MPC_THR_HOVER, ArduCopter's
        MOT_THST_HOVER: what their hover-thrust estimators converge to)."""
        return self.mass_kg * GRAVITY_MPS2 / self.max_thrust_n


# X layout, body FLU: motor positions (front-left, front-right, rear-right, rear-left) per arm length,
# and spin direction (+1 counter-clockwise seen from above: its drag torque yaws the body clockwise)
MOTOR_DIRS = ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))
MOTOR_SPIN = (1.0, -1.0, 1.0, -1.0)


def mixer_matrix(af: Airframe) -> list[list[float]]:
    """(4, 4) map from motor thrusts to [collective, roll torque, pitch torque, yaw torque] (rows)."""
    a = af.arm_m
    return [[1.0] * 4, [d[1] * a for d in MOTOR_DIRS], [-d[0] * a for d in MOTOR_DIRS],
            [s * af.yaw_torque_per_thrust_m for s in MOTOR_SPIN]]


def _airframe_dir() -> Path:
    return Path(str(resources.files("companion.vehicle").joinpath("airframes")))


def airframe_names() -> list[str]:
    return sorted(p.stem for p in _airframe_dir().glob("*.toml"))


def parse_airframe(data: dict[str, Any], where: str) -> Airframe:
    names = {f.name for f in fields(Airframe)}
    missing = sorted(names - set(data))
    unknown = sorted(set(data) - names)
    if missing or unknown:
        raise AirframeError(f"{where}: missing fields {missing}, unknown fields {unknown}")
    values: dict[str, Any] = {"name": str(data["name"])}
    for f in fields(Airframe):
        if f.name == "name":
            continue
        v = data[f.name]
        if f.name == "inertia_kgm2":
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) and x > 0 for x in v)):
                raise AirframeError(f"{where}.inertia_kgm2 must be 3 positive numbers, got {v!r}")
            values[f.name] = (float(v[0]), float(v[1]), float(v[2]))
            continue
        if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise AirframeError(f"{where}.{f.name} must be a finite number >= 0, got {v!r}")
        values[f.name] = float(v)
    af = Airframe(**values)
    if af.thrust_to_weight <= 1.0:
        raise AirframeError(f"{where}: max_thrust_per_motor_n gives thrust-to-weight "
                            f"{af.thrust_to_weight:.2f} <= 1; the vehicle could not hover")
    if not 0 < af.max_tilt_rad < math.pi / 2:
        raise AirframeError(f"{where}.max_tilt_rad must lie in (0, pi/2)")
    if not af.max_yaw_rate_rad_s > 0:        # the heading setpoint turns at it (companion.guidance.look)
        raise AirframeError(f"{where}.max_yaw_rate_rad_s must be > 0, got {af.max_yaw_rate_rad_s!r}")
    return af


def load_airframe(name_or_path: str = "ardrone2-indoor") -> Airframe:
    path = Path(name_or_path)
    if not (path.suffix == ".toml" and path.exists()):
        path = _airframe_dir() / f"{name_or_path}.toml"
        if not path.exists():
            raise AirframeError(f"unknown airframe {name_or_path!r}; known: {airframe_names()}")
    return parse_airframe(read_toml(path, AirframeError, "airframe file"), path.name)
