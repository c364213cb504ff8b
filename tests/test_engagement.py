"""Auto-engagement against PX4's home-relative takeoff and the link-outage policy, with real pymavlink frames."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.service import Phase, Reason
from tests.autopilot_helpers import PX4_LOITER, PX4_OFFBOARD, PX4_POSCTL, Autopilot, config

EMPTY = [4001] * 72


def _to_climb(ap: Autopilot, ground_ned_z: float) -> None:
    """Disarmed on the ground -> armed -> takeoff accepted: the service is in its climb phase."""
    ap.heartbeat(PX4_POSCTL, armed=False)
    ap.step(pos_ned=(0.0, 0.0, ground_ned_z))
    assert ap.svc.phase is Phase.ARM
    ap.heartbeat(PX4_POSCTL, armed=True)
    ap.step(pos_ned=(0.0, 0.0, ground_ned_z))
    ap.step(dt_s=1.0, pos_ned=(0.0, 0.0, ground_ned_z))
    assert M.MAV_CMD_NAV_TAKEOFF in [c.command for c in ap.sent("COMMAND_LONG")]
    ap.feed(M.MAVLink_command_ack_message(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED))
    ap.step(pos_ned=(0.0, 0.0, ground_ned_z))
    assert ap.svc.phase is Phase.CLIMB


def _climb(ap: Autopilot, ground_ned_z: float, height_m: float, seconds: float, from_m: float = 0.0) -> None:
    """PX4 climbs at 1 m/s from from_m to height_m above the ground, then holds there for the rest of the time."""
    t0 = ap.ms
    while ap.ms - t0 < seconds * 1000:
        h = min(height_m, from_m + (ap.ms - t0) / 1000.0)
        ap.step(pos_ned=(0.0, 0.0, ground_ned_z - h), vel_ned=(0.0, 0.0, -1.0 if h < height_m else 0.0))


@pytest.mark.parametrize("home_ned_z", [0.4, -0.35])
def test_climb_is_judged_above_home_position_not_local_zero(tmp_path: Path, home_ned_z: float) -> None:
    ap = Autopilot(config(tmp_path, **{"engage.auto": True, "engage.takeoff_alt_m": 2.0}))
    ap.feed(M.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, home_ned_z, [1, 0, 0, 0], 0, 0, 0))
    _to_climb(ap, home_ned_z)
    _climb(ap, home_ned_z, 1.7, 1.6)                  # 1.6 m above home: not there yet
    assert ap.svc.phase is Phase.CLIMB
    _climb(ap, home_ned_z, 1.9, 2.0)                  # 1.9 m: within 0.2 m of 2 m above home, whatever local z
    assert ap.svc.phase in (Phase.STREAM, Phase.SWITCH)
    assert ap.view.pos_m[2] == pytest.approx(1.9 - home_ned_z)


def test_without_home_position_the_height_at_arming_on_the_ground_is_home(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path, **{"engage.auto": True, "engage.takeoff_alt_m": 1.0}))
    ap.feed(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND))
    _to_climb(ap, 0.6)                                # armed 0.6 m below the local origin
    assert ap.view.home_z_m() == pytest.approx(-0.6)
    _climb(ap, 0.6, 0.5, 2.0)
    assert ap.svc.phase is Phase.CLIMB                # 0.5 m above home; local z still -0.1
    _climb(ap, 0.6, 0.85, 2.0)
    assert ap.svc.phase in (Phase.STREAM, Phase.SWITCH)


def test_a_climb_that_stops_short_moves_on_after_the_timeout(tmp_path: Path) -> None:
    ap = Autopilot(config(tmp_path, **{"engage.auto": True, "engage.takeoff_alt_m": 3.0,
                                       "engage.climb_timeout_s": 6.0}))
    _to_climb(ap, 0.0)
    _climb(ap, 0.0, 2.4, 5.0)                         # levels off at 2.4 m of 3: still climbing phase
    assert ap.svc.phase is Phase.CLIMB
    _climb(ap, 0.0, 2.4, 1.5, from_m=2.4)             # past 6 s and not climbing: go on
    assert ap.svc.phase in (Phase.STREAM, Phase.SWITCH)
    low = Autopilot(config(tmp_path, **{"engage.auto": True, "engage.takeoff_alt_m": 3.0,
                                        "engage.climb_timeout_s": 2.0}))
    _to_climb(low, 0.0)
    _climb(low, 0.0, 1.0, 6.0)                        # stuck at a third of it: not a takeoff, keep waiting
    assert low.svc.phase is Phase.CLIMB


def _engaged(tmp_path: Path) -> Autopilot:
    """A real-time (not lockstep) auto-engaged service, flying in OFFBOARD."""
    ap = Autopilot(config(tmp_path, lockstep=False, **{"engage.auto": True}))
    ap.heartbeat(PX4_OFFBOARD)
    _fly(ap, 3)
    assert ap.svc.phase is Phase.ENGAGED and ap.svc.reason is Reason.OK
    return ap


def _fly(ap: Autopilot, ticks: int, dt_s: float = 0.0) -> None:
    """Ticks of state and scans; dt_s moves the service's (monotonic) clock on by that much each."""
    for _ in range(ticks):
        ap.svc._t0 -= dt_s
        ap.ms += 20
        ap.scan(EMPTY)
        ap.state()


def _stall(ap: Autopilot, seconds: float) -> None:
    """The autopilot goes silent for `seconds` of the service's clock; its timer ticks meanwhile."""
    ap.svc._t0 -= seconds
    ap.svc.tick()
    assert ap.svc.reason is Reason.LINK_LOST


def _toward_goal(ap: Autopilot) -> bool:
    sp = ap.sent("SET_POSITION_TARGET_LOCAL_NED")[-1]
    # cruise: the velocity points NED north, toward the goal 5 m north (ramping up from rest)
    return bool(ap.svc.reason is Reason.OK and sp.vx > 0.0 and abs(sp.vy) <= 1e-3 * sp.vx)


def test_autopilot_frames_of_any_kind_keep_the_link_fresh(tmp_path: Path) -> None:
    ap = _engaged(tmp_path)
    v = ap.view
    hb = v.heartbeat_t
    ap.svc._t0 -= 3.0                                  # 3 s of state and scans, no HEARTBEAT
    ap.feed(M.MAVLink_attitude_quaternion_message(ap.ms, 1.0, 0.0, 0.0, 0.0, 0, 0, 0))
    assert v.autopilot_t == pytest.approx(ap.svc.now(), abs=0.05) and v.autopilot_t - hb > 2.9
    assert v.resumed_t == v.autopilot_t                # 3 s of silence before it: an outage, now over
    sensor = v.autopilot_t
    ap.svc._t0 -= 1.0
    ap.scan(EMPTY, src=(1, 158))                      # a companion-side sensor is not the autopilot
    assert v.autopilot_t == sensor


def test_after_an_outage_the_autopilot_still_in_offboard_is_commanded_again(tmp_path: Path) -> None:
    ap = _engaged(tmp_path)
    n = len(ap.sent("SET_POSITION_TARGET_LOCAL_NED"))
    _stall(ap, 2.0)
    assert len(ap.sent("SET_POSITION_TARGET_LOCAL_NED")) == n          # nothing sent while the link is out
    ap.heartbeat(PX4_OFFBOARD)
    _fly(ap, 2)
    assert ap.svc.phase is Phase.ENGAGED and _toward_goal(ap)


def test_after_an_outage_the_autopilots_failsafe_mode_is_taken_back_once(tmp_path: Path) -> None:
    ap = _engaged(tmp_path)
    _stall(ap, 2.0)
    ap.heartbeat(PX4_LOITER)                          # PX4's offboard-loss failsafe: hold
    _fly(ap, 1)
    assert ap.svc.phase is Phase.STREAM
    assert any("retaking" in m.text for m in ap.sent("STATUSTEXT"))
    _fly(ap, 1)
    ap.svc._t0 -= 1.3                                 # streamed for PX4's 1.2 s: ask for OFFBOARD
    _fly(ap, 2)
    sets = [c for c in ap.sent("COMMAND_LONG") if c.command == M.MAV_CMD_DO_SET_MODE]
    assert ap.svc.phase is Phase.SWITCH and sets and sets[-1].param2 == 6
    ap.heartbeat(PX4_OFFBOARD)
    _fly(ap, 1)
    assert ap.svc.phase is Phase.ENGAGED and _toward_goal(ap)
    _fly(ap, 16, dt_s=0.25)                           # 4 s later, the link up all along, the pilot takes POSCTL
    ap.heartbeat(PX4_POSCTL)
    _fly(ap, 1)
    assert ap.svc.phase is Phase.RELEASED


def test_the_pilots_mode_releases_until_offboard_is_selected_again(tmp_path: Path) -> None:
    ap = _engaged(tmp_path)
    ap.heartbeat(PX4_POSCTL)                          # the pilot takes over, link up
    _fly(ap, 5)
    assert ap.svc.phase is Phase.RELEASED and ap.svc.reason is Reason.NOT_ENGAGED
    assert any("pilot took control" in m.text for m in ap.sent("STATUSTEXT"))
    held = ap.sent("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (held.x, held.y, held.z) == (0.0, 0.0, -1.0)                  # PX4: "hold here" keeps OFFBOARD selectable
    assert not [c for c in ap.sent("COMMAND_LONG") if c.command == M.MAV_CMD_DO_SET_MODE]   # never takes it back
    ap.heartbeat(PX4_OFFBOARD)                        # the pilot hands it back
    _fly(ap, 1)
    assert ap.svc.phase is Phase.ENGAGED and _toward_goal(ap)
    assert any("selected again" in m.text for m in ap.sent("STATUSTEXT"))


def test_stall_policy_needs_a_real_outage(tmp_path: Path) -> None:
    ap = _engaged(tmp_path)
    ap.svc._t0 -= 1.0                                 # a 1 s gap is jitter, not an outage (link_timeout_s 1.5)
    ap.heartbeat(PX4_LOITER)
    _fly(ap, 1)
    assert ap.svc.phase is Phase.RELEASED and not math.isfinite(ap.view.resumed_t)
