"""Auto-engagement (SITL, bench): arm, take off, stream setpoints, switch into offboard; a table of phases.

Climb: the takeoff is done when the height above home (HOME_POSITION, else where the vehicle armed) is
within `climb_tolerance_m` of engage.takeoff_alt_m, or when after engage.climb_timeout_s the climb has
stopped above half of it (an autopilot that levels off short of the asked altitude).
Link outages (no autopilot frame for failsafe.link_timeout_s; the tick sends nothing meanwhile):
- the autopilot comes back still in OFFBOARD/GUIDED: commanding goes on (ArduCopter stays in GUIDED);
- it comes back in another mode, first seen within OUTAGE_MODE_S of its return: that is its own
  offboard-loss failsafe (PX4), not a pilot, so auto-engage takes offboard back the way it took it first
  (stream, then ask for the mode);
- a mode change while the link is up is the pilot's: stand by (RELEASED) until OFFBOARD/GUIDED is
  selected again, by the pilot or a ground station, then command again (on PX4 the service's "hold here"
  stream keeps OFFBOARD selectable meanwhile).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as M

from companion.config import EngageConfig
from companion.service.commander import Commander
from companion.service.fusion import VehicleView

log = logging.getLogger("companion")
CLIMB_STOPPED_MPS = 0.1
OUTAGE_MODE_S = 3.0
COMMAND_EVERY_S = 1.0       # a phase repeats its command (arm, takeoff, mode) at most this often


class Phase(Enum):
    """Auto-engagement (SITL, bench): what the service itself does to get into offboard."""

    WAIT = "wait"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    STREAM = "stream"
    SWITCH = "switch"
    ENGAGED = "engaged"
    RELEASED = "released"        # the pilot took another mode: we stop commanding


def climb_tolerance_m(alt_m: float) -> float:
    """How far below the asked altitude a takeoff counts as done: PX4 and ArduCopter end their takeoffs a
    little short and settle there."""
    return max(0.2, 0.1 * alt_m)


@dataclass
class Engager:
    """The phase, when it began, and when a command last went out."""

    view: VehicleView
    commander: Commander
    cfg: EngageConfig
    phase: Phase = Phase.WAIT
    phase_t: float = 0.0
    last_cmd_t: float = -math.inf

    def step(self, t: float) -> None:
        """One tick's engagement: the phase's step, then a pilot's mode change seen while engaged."""
        due = t - self.last_cmd_t >= COMMAND_EVERY_S
        nxt = _PHASES[self.phase](self, t, due)
        if nxt is not self.phase:
            log.info("engage %s -> %s at t=%.2f", self.phase.value, nxt.value, t)
            self.phase, self.phase_t = nxt, t
        if self.phase is Phase.ENGAGED and not self.view.offboard:
            self.phase = Phase.RELEASED
            self.commander.statustext("companion: pilot took control, standing by")

    def above_home_m(self) -> float:
        return float(self.view.pos_m[2]) - self.view.home_z_m()

    def _command(self, t: float, cmd: int, *params: float) -> None:
        self.commander.command(cmd, *params)
        self.last_cmd_t = t

    def _set_mode(self, t: float, custom_mode: int) -> None:
        d = self.view.dialect
        assert d is not None
        self.commander.set_mode(d, custom_mode)
        self.last_cmd_t = t


def _wait(e: Engager, t: float, due: bool) -> Phase:
    v = e.view
    if v.offboard:
        return Phase.ENGAGED
    if math.isfinite(v.state_t) and v.dialect is not None:
        alt = e.cfg.takeoff_alt_m
        return Phase.ARM if not v.armed else Phase.STREAM if e.above_home_m() >= alt - climb_tolerance_m(alt) \
            else Phase.TAKEOFF
    return Phase.WAIT


def _arm(e: Engager, t: float, due: bool) -> Phase:
    v = e.view
    if v.armed:
        return Phase.TAKEOFF
    d = v.dialect
    if due and d is not None:
        if d.takeoff_alt_param:              # PX4 climbs to MIS_TAKEOFF_ALT on NAV_TAKEOFF
            e.commander.param_set(d.takeoff_alt_param, e.cfg.takeoff_alt_m)
        elif d.arms_in_offboard_mode and not v.offboard:     # ArduCopter: a guided takeoff arms in GUIDED
            e._set_mode(t, d.offboard_mode)
            return Phase.ARM
        e._command(t, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    return Phase.ARM


def _takeoff(e: Engager, t: float, due: bool) -> Phase:
    if due:
        d = e.view.dialect
        # PX4: NaN altitude = its MIS_TAKEOFF_ALT; ArduCopter: param 7 is the altitude above home
        if d is not None and not d.takeoff_alt_param:
            e._command(t, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e.cfg.takeoff_alt_m)
        else:
            e._command(t, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    return Phase.CLIMB if e.view.acks.get(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED else Phase.TAKEOFF


def _climb(e: Engager, t: float, due: bool) -> Phase:
    v = e.view
    if not v.armed:
        return Phase.ARM
    alt, above = e.cfg.takeoff_alt_m, e.above_home_m()
    if above >= alt - climb_tolerance_m(alt):
        return Phase.STREAM
    if t - e.phase_t >= e.cfg.climb_timeout_s and above >= 0.5 * alt \
            and abs(float(v.vel_mps[2])) < CLIMB_STOPPED_MPS:
        log.info("the climb stopped %.2f m above home (asked for %.2f m): going on from there", above, alt)
        return Phase.STREAM
    return Phase.CLIMB


def _stream(e: Engager, t: float, due: bool) -> Phase:
    d = e.view.dialect
    need = d.min_stream_s if d is not None else 1.2
    return Phase.SWITCH if t - e.phase_t >= need else Phase.STREAM


def _switch(e: Engager, t: float, due: bool) -> Phase:
    v = e.view
    if v.offboard:
        return Phase.ENGAGED
    if due and v.dialect is not None:
        e._set_mode(t, v.dialect.offboard_mode)
    return Phase.SWITCH


def _engaged(e: Engager, t: float, due: bool) -> Phase:
    v = e.view
    if v.offboard:
        return Phase.ENGAGED
    if e.phase_t <= v.resumed_t and t - v.resumed_t <= OUTAGE_MODE_S:
        e.commander.statustext("companion: link back in failsafe, retaking", M.MAV_SEVERITY_WARNING)
        log.warning("the autopilot came back from a link outage in %s: taking offboard back",
                    v.dialect.custom_mode_name(v.custom_mode) if v.dialect is not None else v.custom_mode)
        return Phase.STREAM
    e.commander.statustext("companion: pilot took control, standing by")
    return Phase.RELEASED


def _released(e: Engager, t: float, due: bool) -> Phase:
    if e.view.offboard:
        e.commander.statustext("companion: offboard selected again, commanding")
        return Phase.ENGAGED
    return Phase.RELEASED


_PHASES: dict[Phase, Callable[[Engager, float, bool], Phase]] = {
    Phase.WAIT: _wait, Phase.ARM: _arm, Phase.TAKEOFF: _takeoff, Phase.CLIMB: _climb, Phase.STREAM: _stream,
    Phase.SWITCH: _switch, Phase.ENGAGED: _engaged, Phase.RELEASED: _released}
