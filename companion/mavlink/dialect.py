"""What differs between PX4 and ArduPilot Copter for an offboard companion (design.md section 8)."""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as M

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE = 1 | 2 | 4
VEL_IGNORE = 8 | 16 | 32
ACC_IGNORE = 64 | 128 | 256
FORCE = 512
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048
# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE = 128
THROTTLE_IGNORE = 64


@dataclass(frozen=True, slots=True)
class Dialect:
    name: str
    offboard_mode: int          # custom_mode value of the mode that follows companion setpoints
    hold_mode: int
    mask_pos: int
    mask_vel: int
    mask_posvel: int
    min_stream_s: float         # setpoints must stream this long before switching into offboard_mode

    def custom_mode_name(self, custom_mode: int) -> str:
        return _MODE_NAMES.get((self.name, custom_mode), f"{self.name}:{custom_mode}")


def _px4(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


PX4 = Dialect("px4", offboard_mode=_px4(6, 0), hold_mode=_px4(4, 3),
              mask_pos=VEL_IGNORE | ACC_IGNORE | YAW_RATE_IGNORE,
              mask_vel=POS_IGNORE | ACC_IGNORE | YAW_RATE_IGNORE,
              mask_posvel=ACC_IGNORE | YAW_RATE_IGNORE, min_stream_s=1.2)
# ArduCopter GUIDED (mode 4) accepts these exact masks; FORCE is rejected, yaw is ignored (3576 etc.)
ARDUPILOT = Dialect("ardupilot", offboard_mode=4, hold_mode=5,
                    mask_pos=3576, mask_vel=3527, mask_posvel=3520, min_stream_s=0.0)

_MODE_NAMES = {("px4", _px4(3, 0)): "POSCTL", ("px4", _px4(6, 0)): "OFFBOARD", ("px4", _px4(4, 2)): "AUTO.TAKEOFF",
               ("px4", _px4(4, 3)): "AUTO.LOITER", ("px4", _px4(4, 6)): "AUTO.LAND", ("ardupilot", 4): "GUIDED",
               ("ardupilot", 5): "LOITER", ("ardupilot", 9): "LAND", ("ardupilot", 0): "STABILIZE"}

BY_AUTOPILOT = {M.MAV_AUTOPILOT_PX4: PX4, M.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}


def dialect_for(autopilot: int) -> Dialect | None:
    """The dialect for HEARTBEAT.autopilot, or None for autopilots the service does not fly."""
    return BY_AUTOPILOT.get(autopilot)
