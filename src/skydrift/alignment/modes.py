"""Flight modes: the autopilot's mode changes over a log, as ``(t_s, name)``.

Every reader fills ``LogData.flight_modes`` from its own source, with one name table
per autopilot so that a report shows the same word for the same mode whatever the
file type:

* MAVLink tlogs: the vehicle's HEARTBEAT (``base_mode``, ``custom_mode``), named by
  pymavlink (``mode_string_v10``: PX4's and ArduPilot's custom modes);
* PX4 ULog: ``vehicle_status.nav_state``, named with pymavlink's PX4 words where the
  mode has one (``NAV_STATE_NAMES``);
* ArduPilot DataFlash: the ``MODE`` message's mode number, named by pymavlink's
  table for the vehicle type (``mode_mapping_bynumber``).

Only changes are kept: a mode repeated by the next report is not a new entry.
"""

from __future__ import annotations

import math

from pymavlink import mavutil

__all__ = ["ModeLog", "NAV_STATE_NAMES", "px4_nav_state_name", "ardupilot_mode_name"]

# Written by hand because no installed library names PX4's navigation states: pyulog
# carries the field, not the enum (PX4 msg/VehicleStatus.msg, NAVIGATION_STATE_*; the
# values below have kept their meaning since PX4 v1.9).  Where pymavlink has a word for
# the same mode over MAVLink (interpret_px4_mode), the same word is used, so a tlog and
# a ULog of one flight show the same names.
NAV_STATE_NAMES = {
    0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "MISSION", 4: "LOITER", 5: "RTL", 10: "ACRO",
    12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STABILIZED", 17: "TAKEOFF", 18: "LAND",
    19: "FOLLOWME", 20: "PRECLAND", 21: "ORBIT", 22: "VTOL_TAKEOFF",
    **{23 + i: f"EXTERNAL{i + 1}" for i in range(8)},
}


def px4_nav_state_name(nav_state: float) -> str:
    """Name of a PX4 ``vehicle_status.nav_state`` (``"nav_state N"`` when unknown)."""
    n = int(nav_state)
    return NAV_STATE_NAMES.get(n, f"nav_state {n}")


def ardupilot_mode_name(mode: float, mav_type: int | None) -> str:
    """Name of an ArduPilot mode number for the vehicle type (MAV_TYPE; copter when unknown)."""
    n = int(mode)
    table = mavutil.mode_mapping_bynumber(mav_type if mav_type is not None else mavutil.mavlink.MAV_TYPE_QUADROTOR)
    return (table or {}).get(n, f"mode {n}")


class ModeLog:
    """Collects mode reports into changes (streaming: one ``update`` per report).

    Attributes
    ----------
    changes : list of (t_s, name), the first report and every change after it.
    skipped : reports with a non-finite time or value (counted, not kept).
    """

    def __init__(self) -> None:
        self.changes: list[tuple[float, str]] = []
        self.skipped = 0

    def update(self, t_s: float, name: str) -> None:
        """One mode report at ``t_s`` (s, the log's time axis)."""
        if not math.isfinite(t_s):
            self.skipped += 1
            return
        if not self.changes or self.changes[-1][1] != name:
            self.changes.append((float(t_s), name))

    def extend(self, t_s, values, name_of) -> "ModeLog":
        """Reports ``values`` at times ``t_s`` (s), named by ``name_of(value)``; non-finite values are skipped."""
        for t, v in zip(t_s, values):
            v = float(v)
            if not math.isfinite(v):
                self.skipped += 1
                continue
            self.update(float(t), name_of(v))
        return self
