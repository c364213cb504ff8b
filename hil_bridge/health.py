"""SYS_STATUS sensor bits filled by PX4's rule (its mavlink SYS_STATUS stream, from the health report).

For each component PX4 reports: `present` if the vehicle has it; `health` unless it has an error or
a warning (so a component the vehicle lacks and does not need reads healthy); `enabled` if present
or unhealthy (required but missing). PREARM_CHECK is a health bit only, set while arming is possible.
PX4 leaves the geofence bit out of its table; here it follows the same rule (no fence: not present,
not enabled, healthy), because MAVProxy reads a clear geofence health bit as a fence breach.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

# (bit, present on the simulated vehicle): the components PX4 reports, plus the geofence
COMPONENTS: tuple[tuple[int, bool], ...] = (
    (M.MAV_SYS_STATUS_SENSOR_BATTERY, True),
    (M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, True),
    (M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, True),
    (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, True),
    (M.MAV_SYS_STATUS_SENSOR_3D_MAG, True),
    (M.MAV_SYS_STATUS_SENSOR_GPS, True),
    (M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER, False),           # no RC, and none required
    (M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION, True),  # attitude estimate
    (M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, True),     # local position estimate
    (M.MAV_SYS_STATUS_AHRS, True),
    (M.MAV_SYS_STATUS_LOGGING, False),
    (M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, True),
    (M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE, False),
    (M.MAV_SYS_STATUS_GEOFENCE, False),
)
# the extended field: PX4 reports the parachute (recovery system) there; the vehicle has none
EXTENDED: tuple[tuple[int, bool], ...] = ((M.MAV_SYS_STATUS_RECOVERY_SYSTEM, False),)


@dataclass(frozen=True, slots=True)
class SensorBits:
    present: int
    enabled: int
    health: int


def fill(components: tuple[tuple[int, bool], ...], faulty: int = 0) -> SensorBits:
    """PX4's rule over (bit, present) pairs; `faulty` holds the bits with an error or warning."""
    present = enabled = health = 0
    for bit, here in components:
        if here:
            present |= bit
        if not faulty & bit:
            health |= bit
        if here or faulty & bit:
            enabled |= bit
    return SensorBits(present, enabled, health)


def sys_status_bits(can_arm: bool, crashed: bool) -> tuple[SensorBits, SensorBits]:
    """(main, extended) bits: a crash faults the motor outputs; PREARM_CHECK health while arming is possible."""
    main = fill(COMPONENTS, M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS if crashed else 0)
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK if can_arm else 0
    return SensorBits(main.present, main.enabled, main.health | prearm), fill(EXTENDED)
