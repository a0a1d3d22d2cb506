"""ArduPilot SITL motor cut (../shared/data/real, skipped when absent): warned at once, before ArduPilot.

One ArduCopter 4.2 SITL flight (QUAD/X, GUIDED, DataFlash at 10 Hz): after lift-off and a hover,
motor 1 is taken out of the mixer (the parameter ``SERVO1_FUNCTION`` set 33 -> 1, logged as PARM,
the ground truth of the onset); ArduPilot's own "Potential Thrust Loss" message follows 2.8 s later
and the vehicle hits the ground. There is no other flight of this vehicle, so the profile is
calibrated on this flight's own hover up to half a second before the cut (about 11 s: a thin,
in-sample calibration, which says nothing about false warnings; what is tested is that the
fault's stretch is read from DataFlash, scored up to the end of the data and found).
"""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from skydrift.alignment.logs import read_log
from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector

PRE_FAULT_MARGIN_S = 0.5
"""Calibration uses the hover up to this long before the cut (s)."""


def _events_s(path) -> tuple[float, float, float]:
    """(first record, the cut, ArduPilot's thrust-loss message) in seconds of the log's boot clock."""
    log = mavutil.mavlink_connection(str(path))
    first = cut = thrust_loss = None
    while (m := log.recv_match(type=["PARM", "MSG"])) is not None:
        t = m.TimeUS / 1e6
        first = t if first is None else first
        if m.get_type() == "PARM" and m.Name == "SERVO1_FUNCTION" and m.Value != 33 and cut is None:
            cut = t
        if m.get_type() == "MSG" and "Thrust Loss" in m.Message and thrust_loss is None:
            thrust_loss = t
    assert first is not None and cut is not None and thrust_loss is not None
    return first, cut, thrust_loss


@pytest.mark.shared_data
def test_a_motor_cut_warns_within_a_second_and_before_the_autopilot(shared_data):
    path = shared_data / "real" / "ardupilot_sitl_motor_fault" / "quad-x_m1.bin"
    if not path.is_file():
        pytest.skip(f"{path} is not present")
    samples = read_log(path).samples
    first_s, cut_s, thrust_loss_s = _events_s(path)
    # the samples' clock starts at the log's first record (DataFlash TimeUS)
    onset_s, autopilot_s = cut_s - first_s, thrust_loss_s - first_s
    assert samples.t_s[-1] > onset_s + 2.0  # the fault's stretch is scored up to the end of the data
    profile = calibrate(samples.select(samples.t_s < onset_s - PRE_FAULT_MARGIN_S), alpha=2.5)
    res = StabilityDriftDetector(profile).run(samples)
    assert res.warnings, "no warning"
    first = res.warnings[0]
    assert onset_s <= first.t_s <= onset_s + 1.0
    assert first.t_s < autopilot_s
    assert first.group in ("attitude", "rate", "angular_rate")  # the rotational dynamics the lost rotor upsets
