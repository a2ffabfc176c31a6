"""The one table of PX4 and ArduPilot Copter modes (roam_mav.modes): the service, the SITL and
analyze name and judge every mode id alike."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from roam_mav import modes
from roam_mav.analyze import core as analyze_core
from roam_mav.service.autopilot import Autopilot
from sitl import vehicle as sitl_vehicle

AP_ID = {modes.PX4: modes.MAV_AUTOPILOT_PX4, modes.ARDUPILOT: modes.MAV_AUTOPILOT_ARDUPILOTMEGA}
QUAD = 2


def _all_modes():
    return [m for table in modes.MODES.values() for m in table]


@pytest.mark.parametrize("m", _all_modes(), ids=lambda m: f"{m.kind}-{m.name}")
def test_service_and_analyze_agree_on_every_mode_id(m):
    ap = Autopilot(m.kind)
    assert ap.mode_name(m.custom_mode) == m.name
    assert analyze_core.mode_name(m.custom_mode, AP_ID[m.kind], QUAD) == m.name
    assert ap.is_engaged_mode(m.custom_mode) == m.engaged
    assert analyze_core._is_engaged_mode(m.custom_mode, AP_ID[m.kind], QUAD) == m.engaged


@pytest.mark.parametrize("m", list(sitl_vehicle.MODES.values()), ids=lambda m: m.name)
def test_sitl_modes_are_the_tables(m):
    """Each mode the SITL flies has the table's id and name, the service and analyze read its
    HEARTBEAT as that mode, and the SITL accepts the table's DO_SET_MODE parameters for it."""
    assert modes.by_name(modes.PX4, m.name) == m
    assert Autopilot(modes.PX4).mode_name(m.custom_mode) == m.name
    assert analyze_core.mode_name(m.custom_mode, modes.MAV_AUTOPILOT_PX4, QUAD) == m.name
    assert sitl_vehicle.mode_from_params(*m.set_mode_params()[1:]) is m


def test_what_the_service_asks_for_is_what_the_sitl_flies():
    ap = Autopilot(modes.PX4)
    p1, main = ap.set_mode_params()
    assert p1 == mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert sitl_vehicle.mode_from_params(main, 0) is sitl_vehicle.OFFBOARD
    p1, main, sub = ap.hold_mode_params()
    assert sitl_vehicle.mode_from_params(main, sub) is sitl_vehicle.HOLD
    assert sitl_vehicle.HOLD.hold and sitl_vehicle.OFFBOARD.engaged
    apm = Autopilot(modes.ARDUPILOT)
    assert apm.set_mode_params() == (1.0, 20.0) and apm.engage_mode_name == "GUIDED_NOGPS"
    assert apm.hold_mode_params() == (1.0, 17.0, 0.0)


def test_the_table_matches_the_known_ids():
    """The ids the project relies on (MAVLINK_NOTES, px4_custom_mode.h, ArduCopter's mode.h)."""
    apm = {m.name: m.custom_mode for m in modes.ARDUCOPTER_MODES}
    assert {k: apm[k] for k in ("STABILIZE", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE",
                                "GUIDED_NOGPS")} == {
        "STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17, "GUIDED_NOGPS": 20}
    assert {m.name for m in modes.ARDUCOPTER_MODES if m.engaged} == {"GUIDED", "GUIDED_NOGPS"}
    assert modes.by_name(modes.PX4, "OFFBOARD").custom_mode == 0x60000
    assert modes.by_name(modes.PX4, "AUTO.LOITER").custom_mode == (4 << 16) | (3 << 24)
    assert {m.name for m in modes.PX4_MODES if m.engaged} == {"OFFBOARD"}
    # ArduPilot's names are pymavlink's (what MAVProxy and MAVExplorer show)
    for m in modes.ARDUCOPTER_MODES:
        assert mavutil.mode_mapping_acm[m.custom_mode] == m.name
    for kind, table in modes.MODES.items():
        assert len({m.custom_mode for m in table}) == len(table), kind
        assert len({m.name for m in table}) == len(table), kind


def test_modes_outside_the_table_and_bad_input():
    # PX4: the low 16 bits carry no mode; OFFBOARD with any sub-mode is OFFBOARD
    assert modes.mode_name(modes.PX4, (6 << 16) | (1 << 24) | 0x1234) == "OFFBOARD"
    assert modes.is_engaged(modes.PX4, (6 << 16) | (1 << 24))
    assert modes.mode_name(modes.PX4, (4 << 16) | (7 << 24)) == "AUTO.SUB7"
    assert modes.mode_name(modes.PX4, 42 << 16) == "MAIN42"
    assert not modes.is_engaged(modes.PX4, 42 << 16)
    assert modes.mode_name(modes.ARDUPILOT, 99) == "MODE99"
    assert not modes.is_engaged(modes.ARDUPILOT, 99)
    with pytest.raises(ValueError, match="px4, ardupilot"):
        modes.mode_name("inav", 0)
    with pytest.raises(ValueError, match="no px4 mode 'AUTO_LOITER'"):
        modes.by_name(modes.PX4, "AUTO_LOITER")
    with pytest.raises(ValueError, match="px4 or ardupilot"):
        Autopilot("apm")


def test_analyze_names_other_ardupilot_vehicles_by_their_own_table():
    """The table is Copter's; an ArduPilot plane (MAV_TYPE_FIXED_WING) numbers its modes
    differently (GUIDED 15, which analyze still counts as engaged)."""
    ml = mavutil.mavlink
    apm = modes.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert analyze_core.mode_name(15, apm, ml.MAV_TYPE_FIXED_WING) == "GUIDED"
    assert analyze_core._is_engaged_mode(15, apm, ml.MAV_TYPE_FIXED_WING)
    assert not analyze_core._is_engaged_mode(20, apm, ml.MAV_TYPE_FIXED_WING)
    assert analyze_core.mode_name(20, apm, ml.MAV_TYPE_HEXAROTOR) == "GUIDED_NOGPS"


def test_px4_nav_states_map_to_the_modes_px4_reports():
    """A ULog records vehicle_status.nav_state; analyze names it as the HEARTBEAT would
    (PX4 commander's get_px4_custom_mode)."""
    cm = modes.px4_custom_mode_of_nav_state
    name = {n: modes.mode_name(modes.PX4, cm(n)) for n in (0, 2, 4, 12, 14, 18)}
    assert name == {0: "MANUAL", 2: "POSCTL", 4: "AUTO.LOITER", 12: "AUTO.LAND", 14: "OFFBOARD",
                    18: "AUTO.LAND"}
    assert modes.is_engaged(modes.PX4, modes.px4_custom_mode_of_nav_state(14))
    assert modes.px4_custom_mode_of_nav_state(99) is None
