"""The commander: what the service says to the autopilot, encoded per dialect (companion.mavlink.dialect).

SET_POSITION_TARGET_LOCAL_NED (position, velocity or both, ENU converted to NED, the heading held
since engagement in the yaw field), SET_ATTITUDE_TARGET (FLU body rates as FRD, the thrust field in
the dialect's meaning), COMMAND_LONG, PARAM_SET, STATUSTEXT and the companion's HEARTBEAT. Setpoints are
stamped with the time_boot_ms of the state they answer (lockstep SITL stays deterministic).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.core import frames
from companion.core.state import FloatArray
from companion.mavlink.dialect import ATT_IGNORE, Dialect
from companion.mavlink.link import Link
from companion.planning.base import CollectiveThrust

IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)      # SET_ATTITUDE_TARGET's attitude, ignored (ATT_IGNORE)
STATUSTEXT_CHARS = 50


def thrust_field(d: Dialect, params: Mapping[str, float], climb_mps: float, vz_mps: float, roll_rad: float,
                 pitch_rad: float, collective: CollectiveThrust | None) -> float:
    """SET_ATTITUDE_TARGET.thrust: on ArduCopter (unless its GUID_OPTIONS says thrust) the climb-rate demand
    for climb_mps, 0.5 holding altitude; elsewhere the normalised collective from the vertical-speed loop
    the rate planner was trained with."""
    if d.climb_thrust is not None and d.climb_thrust.applies(params):
        return d.climb_thrust.thrust(climb_mps, params)
    if collective is None:
        raise TypeError("collective thrust needs a planner with thrust_fraction (planning.base.CollectiveThrust)")
    return collective.thrust_fraction(climb_mps, vz_mps, roll_rad, pitch_rad)


@dataclass
class Commander:
    """Encodes and sends to one autopilot (system, component) over the link."""

    link: Link
    system: int
    component: int
    answer: tuple[int, Any] | None = None     # the last setpoint sent, with the state stamp it answers

    def resend(self, stamp_ms: int) -> bool:
        """Send the answer to the state stamped stamp_ms again, if it was the last one (a repeated state)."""
        if self.answer is None or self.answer[0] != stamp_ms:
            return False
        self.link.send(self.answer[1])
        return True

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG; params left out are 0."""
        p = list(params) + [0.0] * (7 - len(params))
        self.link.send(self.link.mav.command_long_encode(self.system, self.component, cmd, 0, *p))

    def set_mode(self, d: Dialect, custom_mode: int) -> None:
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *d.mode_params(custom_mode))

    def param_set(self, name: str, value: float) -> None:
        self.link.send(self.link.mav.param_set_encode(self.system, self.component, name.encode(), value,
                                                      M.MAV_PARAM_TYPE_REAL32))

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:STATUSTEXT_CHARS]))

    def heartbeat(self) -> None:
        self.link.send(self.link.mav.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      M.MAV_STATE_ACTIVE))

    def setpoint(self, d: Dialect, stamp_ms: int, pos_m: FloatArray, vel_mps: FloatArray, mode: str,
                 yaw_enu_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED for a setpoint mode (both dialects follow the yaw field)."""
        p = frames.enu_to_ned_xyz(*np.asarray(pos_m, dtype=np.float64).tolist())    # scalars: every tick
        v = frames.enu_to_ned_xyz(*np.asarray(vel_mps, dtype=np.float64).tolist())
        msg = self.link.mav.set_position_target_local_ned_encode(
            stamp_ms, self.system, self.component, M.MAV_FRAME_LOCAL_NED, d.setpoint_mask(mode),
            *p, *v, 0.0, 0.0, 0.0, frames.yaw_enu_to_ned(yaw_enu_rad), 0.0)
        self.link.send(msg)
        self.answer = (stamp_ms, msg)

    def rates(self, stamp_ms: int, rates_flu_rad_s: FloatArray, thrust: float) -> None:
        """SET_ATTITUDE_TARGET: body rates (FLU in, FRD on the wire) and the thrust field as given."""
        p, q, r = frames.flu_to_frd(rates_flu_rad_s).tolist()
        msg = self.link.mav.set_attitude_target_encode(stamp_ms, self.system, self.component, ATT_IGNORE,
                                                       list(IDENTITY_QUAT), p, q, r, thrust)
        self.link.send(msg)
        self.answer = (stamp_ms, msg)
