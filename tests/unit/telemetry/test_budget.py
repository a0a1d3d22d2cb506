"""Link budget: bytes per message on the wire, the rate that fits, and what the profile can score."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.errors import ProfileMismatchError, TelemetryError
from skydrift.telemetry.budget import message_wire_bytes, plan_rate, serial_budget_bytes_s


@pytest.mark.parametrize("name", ["HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ACTUATOR_OUTPUT_STATUS"])
def test_wire_bytes_equal_a_packed_full_frame(name):
    # pack a message whose every field is non-zero (MAVLink 2 cuts trailing zeros: this is the worst case)
    cls = mavlink2.mavlink_map[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")]
    args = []
    for ftype, alen in zip(cls.fieldtypes, cls.array_lengths):
        one = 1 if ftype.startswith(("uint", "int", "char")) else 1.5
        if ftype == "char":
            args.append(b"x" * (alen or 1))
        else:
            args.append([one] * alen if alen else one)
    buf = cls(*args).pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    assert message_wire_bytes(name) == len(buf)
    assert message_wire_bytes(name, signed=True) == len(buf) + 13


def test_unknown_message_is_a_clear_error():
    with pytest.raises(TelemetryError, match="NOT_A_MESSAGE"):
        message_wire_bytes("NOT_A_MESSAGE")


def test_serial_budget_is_8n1_bytes_times_the_share():
    assert serial_budget_bytes_s(57600) == pytest.approx(0.8 * 5760)
    assert serial_budget_bytes_s(115200, share=1.0) == pytest.approx(11520)
    with pytest.raises(TelemetryError):
        serial_budget_bytes_s(0)


def test_plan_lowers_the_rate_to_fit_and_says_when_it_cannot_be_scored():
    names = ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
    per_round = message_wire_bytes(names[0]) + message_wire_bytes(names[1])
    fits = plan_rate(names, 50.0, 50.0 * per_round + 1, (37.5, 62.5))
    assert fits.rate_hz == 50.0 and not fits.lowered and fits.scorable and fits.problem() is None
    tight = plan_rate(names, 50.0, 20.0 * per_round, (37.5, 62.5))
    assert tight.rate_hz == pytest.approx(20.0) and tight.lowered and not tight.scorable
    assert tight.bytes_per_s == pytest.approx(20.0 * per_round)
    assert "NOT be scored" in tight.problem() and "37.5..62.5" in tight.problem()
    free = plan_rate(names, 50.0, None, (37.5, 62.5))
    assert free.rate_hz == 50.0 and math.isinf(free.budget_bytes_s)
    with pytest.raises(TelemetryError):
        plan_rate(names, 50.0, 0.0, (37.5, 62.5))


def test_scorable_rates_are_what_check_stream_accepts():
    from skydrift.calibration import calibrate
    from skydrift.synthetic import model_flight

    prof = calibrate([model_flight(n=600, dt_s=0.02, seed=1, noise_scale=0.002)], window_s=1.0)
    lo, hi = prof.scorable_rates_hz
    assert lo < prof.sample_rate_hz < hi
    prof.check_stream(sample_rate_hz=lo * 1.001)
    prof.check_stream(sample_rate_hz=hi * 0.999)
    for bad in (lo * 0.99, hi * 1.01):
        with pytest.raises(ProfileMismatchError):
            prof.check_stream(sample_rate_hz=bad)
