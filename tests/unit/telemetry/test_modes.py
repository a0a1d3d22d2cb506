"""Flight-mode names and change tracking (alignment.modes)."""

from __future__ import annotations

import math

from pymavlink import mavutil

from skydrift.alignment.modes import ModeLog, ardupilot_mode_name, px4_nav_state_name


def test_px4_nav_state_names_match_pymavlinks_words_for_the_same_modes():
    # the custom modes PX4 reports over MAVLink for the same navigation states
    # (px4_custom_mode.h: main mode in bits 16-23, sub mode in 24-31)
    over_mavlink = {
        14: (mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0),
        2: (mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL, 0),
        1: (mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL, 0),
        4: (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER),
        5: (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL),
        17: (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF),
        18: (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND),
        3: (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION),
        15: (mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED, 0),
        0: (mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL, 0),
    }
    for nav_state, (main, sub) in over_mavlink.items():
        assert px4_nav_state_name(nav_state) == mavutil.interpret_px4_mode(0, (main << 16) | (sub << 24))
    assert px4_nav_state_name(99) == "nav_state 99"


def test_ardupilot_mode_names_depend_on_the_vehicle_type():
    assert ardupilot_mode_name(16, mavutil.mavlink.MAV_TYPE_QUADROTOR) == "POSHOLD"
    assert ardupilot_mode_name(16, None) == "POSHOLD"  # copter when the type is unknown
    # the same number is another mode on a plane (ArduPlane 10 = AUTO, copter 10 = OF_LOITER)
    assert ardupilot_mode_name(10, mavutil.mavlink.MAV_TYPE_FIXED_WING) == "AUTO"
    assert ardupilot_mode_name(10, mavutil.mavlink.MAV_TYPE_QUADROTOR) == "OF_LOITER"
    assert ardupilot_mode_name(250, None) == "mode 250"


def test_mode_log_keeps_changes_only_and_counts_bad_reports():
    log = ModeLog().extend([0.0, 0.1, 0.2, 0.3, 0.4, 0.5], [4, 4, float("nan"), 14, 14, 4], px4_nav_state_name)
    assert log.changes == [(0.0, "LOITER"), (0.3, "OFFBOARD"), (0.5, "LOITER")]
    assert log.skipped == 1
    log.update(math.nan, "LAND")
    assert log.skipped == 2 and log.changes[-1] == (0.5, "LOITER")
