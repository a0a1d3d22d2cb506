"""RflyMAD HIL motor failures (../shared/data/real, skipped when absent): warned within 1 s of onset.

Four PX4 hardware-in-the-loop cases (real Pixhawk, simulated airframe): a hover, then motor 1's
efficiency drops to 0-60 % (ground truth: the custom topic ``rfly_ctrl_lxl``, ``mode`` turning 1)
and the vehicle is down about 3 s later.  Each case is scored by a profile calibrated on the
pre-fault hovers of the other three (leave one out; 40 s of nominal flight in all, so the
CUSUM's alarm level is high and the limit on the excess has to catch the fault).  The fault's
stretch must be scored up to the end of the airborne data, and no warning may come before onset.
"""

from __future__ import annotations

import numpy as np
import pytest
from pyulog import ULog

from skydrift.alignment.logs import read_log
from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector

CASES = ("TestCase_1_2000000000", "TestCase_3_2000000002", "TestCase_5_2000000004", "TestCase_7_2000000006")
PRE_FAULT_MARGIN_S = 0.5
"""Calibration uses each hover up to this long before its fault."""


@pytest.fixture(scope="module")
def cases(shared_data):
    folder = shared_data / "real" / "rflymad_px4_motor_fault"
    if not folder.is_dir():
        pytest.skip("../shared/data/real/rflymad_px4_motor_fault is not present")
    out = {}
    for name in CASES:
        path = folder / f"{name}.ulg"
        truth = ULog(str(path), ["rfly_ctrl_lxl"])
        d = truth.data_list[0].data
        onset_s = (int(d["timestamp"][np.argmax(d["mode"] == 1)]) - truth.start_timestamp) / 1e6  # the samples' clock
        out[name] = (read_log(path).samples, onset_s)
    return out


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_a_motor_failure_warns_within_a_second_of_onset(cases, name):
    samples, onset_s = cases[name]
    assert samples.t_s[-1] > onset_s + 2.0  # the fault's stretch is scored up to the end of the airborne data
    nominal = [s.select(s.t_s < on - PRE_FAULT_MARGIN_S) for other, (s, on) in cases.items() if other != name]
    profile = calibrate(nominal, alpha=2.5)
    res = StabilityDriftDetector(profile).run(samples)
    assert res.warnings, "no warning"
    first = res.warnings[0]
    assert first.t_s >= onset_s
    assert first.t_s - onset_s <= 1.0
    assert first.group in ("attitude", "rate", "angular_rate")  # the rotational dynamics the failed rotor upsets
