"""Flight modes of the emulated autopilot as PX4 encodes them, and the transition rules as tables."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hil_bridge.autopilot import Autopilot


class Mode(Enum):
    POSCTL = "POSCTL"
    AUTO_TAKEOFF = "AUTO.TAKEOFF"
    AUTO_LOITER = "AUTO.LOITER"
    AUTO_LAND = "AUTO.LAND"
    OFFBOARD = "OFFBOARD"


# PX4 custom_mode = main << 16 | sub << 24 (px4_custom_mode.h)
PX4_MAIN_SUB = {
    Mode.POSCTL: (3, 0), Mode.OFFBOARD: (6, 0), Mode.AUTO_TAKEOFF: (4, 2),
    Mode.AUTO_LOITER: (4, 3), Mode.AUTO_LAND: (4, 6),
}
_BY_MAIN_SUB = {v: k for k, v in PX4_MAIN_SUB.items()}


def px4_custom_mode(mode: Mode) -> int:
    main, sub = PX4_MAIN_SUB[mode]
    return (main << 16) | (sub << 24)


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """The mode for a DO_SET_MODE (main, sub) pair; sub 0 under AUTO means loiter as PX4 does."""
    if main == 4 and sub == 0:
        sub = 3
    return _BY_MAIN_SUB.get((main, sub))


def mode_from_custom(custom_mode: int) -> Mode | None:
    return mode_from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


@dataclass(frozen=True, slots=True)
class Refusal:
    reason: str


def _offboard_ready(ap: Autopilot) -> Refusal | None:
    if not ap.offboard_available():
        return Refusal("no setpoint in COM_OF_LOSS_T")
    return None


def _armed(ap: Autopilot) -> Refusal | None:
    return None if ap.armed else Refusal("arm first")


def _always(ap: Autopilot) -> Refusal | None:
    return None


# what must hold to enter each mode (any current mode may request any target)
ENTRY_GUARDS = {
    Mode.POSCTL: _always,
    Mode.AUTO_LOITER: _always,
    Mode.AUTO_LAND: _always,
    Mode.AUTO_TAKEOFF: _armed,
    Mode.OFFBOARD: _offboard_ready,
}

# modes from which arming is allowed
ARMABLE_MODES = frozenset({Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_TAKEOFF, Mode.OFFBOARD})
