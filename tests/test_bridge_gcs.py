"""What a ground station (MAVProxy, QGroundControl) meets: PX4's NAV_TAKEOFF, mission uploads refused at
once, SYS_STATUS bits as PX4 fills them. Each test plays the ground station with real pymavlink frames."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as hs
from pymavlink.dialects.v20 import ardupilotmega as M

from hil_bridge.autopilot import MAX_TAKEOFF_M
from hil_bridge.bridge import Bridge
from hil_bridge.config import BridgeConfig
from hil_bridge.health import COMPONENTS, fill
from hil_bridge.mavlink_link import LinkConfig
from hil_bridge.modes import Mode
from tests.bridge_helpers import Client, free_port, running_bridge

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop

ACC, DEN = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED
NAN7 = [math.nan] * 7


@pytest.fixture
def gcs() -> Iterator[tuple[object, Client]]:
    """A bridge (MIS_TAKEOFF_ALT 1 m, 4x real time) with the vehicle on the ground, and a ground station."""
    with running_bridge(scenario="single-static", params=(("MIS_TAKEOFF_ALT", 1.0),), speed=4.0) as (bridge, port):
        cl = Client(port)
        yield bridge, cl
        cl.close()


def _hover_at(cl: Client, up_m: float) -> object:
    return cl.wait("LOCAL_POSITION_NED", 15, lambda m: abs(m.z + up_m) < 0.05 and abs(m.vz) < 0.05)


def test_takeoff_refused_says_why(gcs) -> None:  # type: ignore[no-untyped-def]
    _, cl = gcs
    ack, texts = cl.command_texts(M.MAV_CMD_NAV_TAKEOFF, *NAN7)
    assert ack.result == DEN and "Takeoff denied: arm first" in texts, texts
    assert cl.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACC
    ack, texts = cl.command_texts(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 1e6)     # 1000 km AMSL
    assert ack.result == DEN and any("Takeoff denied" in t and "above home" in t for t in texts), texts


def test_mavproxy_takeoff_2_is_read_as_amsl_and_raised_to_the_minimum_as_px4_does(gcs) -> None:  # type: ignore[no-untyped-def]
    bridge, cl = gcs
    assert cl.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACC
    # MAVProxy's `takeoff 2` sends param7 = 2, meant relative; PX4 reads it as 2 m AMSL (home is at 488 m)
    assert cl.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == ACC
    text = cl.wait("STATUSTEXT", 2, lambda m: "minimum takeoff altitude" in m.text)
    assert text is not None and text.text == "Using minimum takeoff altitude: 1.00 m"
    assert text.severity == M.MAV_SEVERITY_CRITICAL                   # PX4 complains when it raises a request
    assert _hover_at(cl, 1.0) is not None
    assert bridge.autopilot.mode is Mode.AUTO_LOITER
    # an AMSL altitude above the minimum is flown to as given, without a complaint
    home_m = cl.wait("HOME_POSITION", 5).altitude / 1000.0
    assert cl.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), home_m + 2.5).result == ACC
    assert _hover_at(cl, 2.5) is not None


def test_nan_param7_takes_mis_takeoff_alt_and_says_so(gcs) -> None:  # type: ignore[no-untyped-def]
    _, cl = gcs
    assert cl.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACC
    assert cl.command(M.MAV_CMD_NAV_TAKEOFF, *NAN7).result == ACC
    text = cl.wait("STATUSTEXT", 2, lambda m: "minimum takeoff altitude" in m.text)
    assert text is not None and text.severity == M.MAV_SEVERITY_INFO
    assert _hover_at(cl, 1.0) is not None


@pytest.mark.parametrize("mission_type", [M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE])
def test_a_mission_upload_is_answered_unsupported_at_once(gcs, mission_type: int) -> None:  # type: ignore[no-untyped-def]
    _, cl = gcs
    cl.mav.mission_count_send(1, 1, 3, mission_type)
    ack = cl.wait("MISSION_ACK", 1)
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == mission_type
    assert ack.target_system == 255 and ack.target_component == 190         # addressed to the uploader
    # an item sent anyway gets the same answer; a download finds the list empty
    cl.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                 0, 0, 0, 0, 473977420, 85455940, 5.0, mission_type)
    assert cl.wait("MISSION_ACK", 1).type == M.MAV_MISSION_UNSUPPORTED
    cl.mav.mission_request_list_send(1, 1, mission_type)
    assert cl.wait("MISSION_COUNT", 1).count == 0
    cl.mav.mission_request_int_send(1, 1, 0, mission_type)
    assert cl.wait("MISSION_ACK", 1).type == M.MAV_MISSION_INVALID_SEQUENCE
    cl.mav.mission_clear_all_send(1, 1, mission_type)
    assert cl.wait("MISSION_ACK", 1).type == M.MAV_MISSION_ACCEPTED


def _mavproxy_fence_breach(ss: object) -> bool:
    """MAVProxy's fence module: a clear geofence health bit is announced as a fence breach."""
    bit = M.MAV_SYS_STATUS_GEOFENCE
    return (ss.onboard_control_sensors_health & bit) != bit  # type: ignore[attr-defined]


def test_sys_status_bits_as_px4_fills_them(gcs) -> None:  # type: ignore[no-untyped-def]
    _, cl = gcs
    ss = cl.wait("SYS_STATUS", 3)
    assert ss is not None and not _mavproxy_fence_breach(ss)
    present, enabled, health = (ss.onboard_control_sensors_present, ss.onboard_control_sensors_enabled,
                                ss.onboard_control_sensors_health)
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, M.MAV_SYS_STATUS_SENSOR_BATTERY,
                M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, M.MAV_SYS_STATUS_AHRS):
        assert present & bit and enabled & bit and health & bit, hex(bit)
    for bit in (M.MAV_SYS_STATUS_GEOFENCE, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER, M.MAV_SYS_STATUS_LOGGING):
        assert not present & bit and not enabled & bit and health & bit, hex(bit)   # absent, not needed: healthy
    assert health & M.MAV_SYS_STATUS_PREARM_CHECK and not present & M.MAV_SYS_STATUS_PREARM_CHECK
    assert ss.onboard_control_sensors_health_extended & M.MAV_SYS_STATUS_RECOVERY_SYSTEM
    assert not ss.onboard_control_sensors_present_extended


@given(hs.integers(min_value=0, max_value=2**32 - 1))
def test_px4_rule_present_is_enabled_and_a_fault_is_enabled_and_unhealthy(faulty: int) -> None:
    bits = fill(COMPONENTS, faulty)
    every = 0
    for bit, here in COMPONENTS:
        every |= bit
        assert bool(bits.present & bit) == here
        assert bool(bits.health & bit) == (not faulty & bit)
        assert bool(bits.enabled & bit) == (here or bool(faulty & bit))
    assert not (bits.present | bits.enabled | bits.health) & ~every        # nothing outside the table


@pytest.fixture(scope="module")
def grounded() -> Iterator[Bridge]:
    """A bridge that is never stepped: the vehicle stands on the ground, armed."""
    links = (LinkConfig("offboard", free_port(), free_port()),)
    b = Bridge.create(replace(BridgeConfig(ground_truth=None), links=links).validate())
    b.autopilot.armed = True
    yield b
    b.close()


@given(hs.floats(min_value=-1e6, max_value=MAX_TAKEOFF_M), hs.floats(min_value=0.5, max_value=20.0))
def test_a_takeoff_goes_to_the_altitude_asked_or_the_minimum_and_complains_only_below_it(
        grounded: Bridge, above_home_m: float, default_m: float) -> None:
    ap = grounded.autopilot
    assert ap.params.set("MIS_TAKEOFF_ALT", default_m) is None
    ap.messages.clear()
    assert ap.landed and ap.takeoff(above_home_m) is None
    assert ap.takeoff_alt_m == max(above_home_m, default_m)             # on the ground: above home
    assert ap.hold_m[2] == pytest.approx(ap.home_m[2] + ap.takeoff_alt_m)
    said = [text for _, text in ap.messages]
    complaint = f"Using minimum takeoff altitude: {default_m:.2f} m"
    assert said == ([complaint] if above_home_m < default_m - 0.1 else [])
