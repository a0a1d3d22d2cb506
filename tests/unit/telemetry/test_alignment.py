"""MavlinkAligner on synthetic PX4/ArduPilot-like message streams (no files needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from skydrift.alignment import MavlinkAligner, rows_to_arrays
from skydrift.frames import quat_from_euler
from skydrift.samples import SampleArrays

from . import mavgen


def feed(al: MavlinkAligner, pairs) -> list:
    out = []
    for t, m in pairs:
        out += al.update(m, t)
    return out


@pytest.fixture(scope="module")
def clean_pairs():
    return mavgen.messages(mavgen.px4_stream(400))


def test_clean_stream_gives_one_sample_per_position_cycle(clean_pairs):
    al = MavlinkAligner()
    samples = feed(al, clean_pairs)
    assert len(samples) == 400
    assert al.stats.segments == 1 and al.stats.gaps == 0 and al.stats.dropped == 0
    arr = SampleArrays.from_samples(samples).validate()
    # vehicle clock: the LOCAL_POSITION_NED stamps (boot 5.008 s + 20 ms k)
    np.testing.assert_allclose(arr.t_boot_s, 5.008 + 0.020 * np.arange(400), atol=1e-9)
    np.testing.assert_allclose(arr.dt_s[1:], 0.020, atol=1e-9)
    assert math.isnan(arr.dt_s[0])
    # t_s counts from the first message fed (a heartbeat at the first cycle's arrival)
    assert 0.0 <= arr.t_s[0] < 0.02
    for k in (0, 137, 399):
        tr = mavgen.truth(k)
        np.testing.assert_allclose(arr.pos_ned_m[k], tr["pos"], atol=1e-5)
        np.testing.assert_allclose(arr.vel_ned_m_s[k], tr["vel"], atol=1e-5)
        np.testing.assert_allclose(arr.q_nb[k], tr["q"], atol=1e-6)
        assert arr.thrust[k] == pytest.approx(tr["thrust"], abs=1e-6)
        np.testing.assert_allclose(arr.rate_sp_frd_rad_s[k], (0.0, 0.0, 0.01), atol=1e-7)
    # motors: the previous cycle's SERVO_OUTPUT_RAW (sent 8 ms after the position)
    np.testing.assert_allclose(arr.motors[1:], np.round(1000 * arr.thrust[:-1]).repeat(4).reshape(-1, 4) / 1000, atol=1.5e-3)
    assert al.missing_streams() == []


def test_estimator_ratios_are_collected(clean_pairs):
    al = MavlinkAligner()
    feed(al, clean_pairs)
    t, ratios = al.estimator_ratios
    assert len(t) == len(ratios) == 80
    np.testing.assert_allclose(ratios[0], (0.1, 0.2, 0.3, 0.05, 0.0, 0.0), atol=1e-7)
    assert all(b > a for a, b in zip(t, t[1:]))


def test_duplicates_are_dropped_and_counted(clean_pairs):
    doubled = []
    for t, m in clean_pairs:
        doubled.append((t, m))
        if m.get_type() == "LOCAL_POSITION_NED":
            doubled.append((t + 1e-4, m))
    al = MavlinkAligner()
    samples = feed(al, doubled)
    assert len(samples) == 400
    assert al.stats.duplicates == 400


def test_out_of_order_position_is_dropped_without_a_new_segment(clean_pairs):
    pairs = list(clean_pairs)
    idx = [i for i, (_, m) in enumerate(pairs) if m.get_type() == "LOCAL_POSITION_NED"]
    i, j = idx[100], idx[101]
    pairs[i], pairs[j] = pairs[j], pairs[i]
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, pairs)).validate()
    assert al.stats.out_of_order == 1
    assert len(arr) == 399
    assert al.stats.segments == 1


def test_non_finite_fields_are_dropped(clean_pairs):
    mav = mavgen.encoder()
    pairs = []
    for t, m in clean_pairs:
        if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == 5008 + 20 * 50:
            m = mavgen.parse(mavlink.MAVLink_local_position_ned_message(m.time_boot_ms, float("nan"), 0, 0, 0, 0, 0).pack(mav))[0]
        if m.get_type() == "ATTITUDE_TARGET" and m.time_boot_ms == 5008 + 20 * 60:
            m = mavgen.parse(mavlink.MAVLink_attitude_target_message(m.time_boot_ms, 0, [1, 0, 0, 0], 0, 0, 0, float("inf")).pack(mav))[0]
        pairs.append((t, m))
    al = MavlinkAligner()
    samples = feed(al, pairs)
    arr = SampleArrays.from_samples(samples).validate()
    assert al.stats.non_finite == 2
    assert np.isfinite(arr.thrust).all() and np.isfinite(arr.pos_ned_m).all()
    assert len(arr) >= 398


def test_gap_starts_a_new_segment_and_is_not_bridged(clean_pairs):
    pairs = [(t, m) for t, m in clean_pairs if not (2.0 <= t - mavgen.T0_UNIX_S - 5.0 < 2.5)]
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, pairs)).validate()
    assert al.stats.gaps == 1
    assert al.stats.segments == 2
    first_after = int(np.flatnonzero(np.diff(arr.segment))[0]) + 1
    assert math.isnan(arr.dt_s[first_after])
    assert arr.t_boot_s[first_after] - arr.t_boot_s[first_after - 1] == pytest.approx(0.52, abs=0.03)
    assert not arr.transition_mask()[first_after - 1]


def test_reboot_is_a_clock_reset_not_a_crash():
    first = mavgen.messages(mavgen.px4_stream(200, boot_ms0=60_000))
    second = mavgen.messages(mavgen.px4_stream(200, boot_ms0=2_000, seed=1))
    shift = first[-1][0] - second[0][0] + 1.0
    pairs = first + [(t + shift, m) for t, m in second]
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, pairs)).validate()
    assert al.stats.clock_resets == 1
    assert len(arr) >= 395
    assert len(np.unique(arr.segment)) == 2
    assert np.all(np.diff(arr.t_s) > 0)  # the arrival clock keeps going


def test_follows_the_first_autopilot_and_counts_other_systems():
    a = mavgen.messages(mavgen.px4_stream(100, sysid=1))
    b = mavgen.messages(mavgen.px4_stream(100, sysid=2, seed=3))
    b = [(t, m) for t, m in b if m.get_srcSystem() == 2]
    pairs = sorted(a + [(t + 1e-3, m) for t, m in b], key=lambda p: p[0])
    al = MavlinkAligner()
    s1 = feed(al, pairs)
    assert al.locked_sysid == 1 and len(s1) == 100
    assert al.stats.other_source > 100
    al2 = MavlinkAligner(sysid=2)
    assert len(feed(al2, pairs)) == 100


def test_missing_streams_and_stale_control():
    mav = mavgen.encoder()
    al = MavlinkAligner()
    assert len(al.missing_streams()) == 3
    for m in mavgen.parse(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)):
        al.update(m, 0.0)  # the autopilot's component: the first attitude is its (not a gimbal's)
    for k in range(20):
        for buf in (mavlink.MAVLink_attitude_quaternion_message(1000 + 20 * k, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]).pack(mav),
                    mavlink.MAVLink_local_position_ned_message(1004 + 20 * k, 0, 0, -1, 0, 0, 0).pack(mav)):
            for m in mavgen.parse(buf):
                assert al.update(m, 0.02 * k) == []
    assert al.missing_streams() == ["ATTITUDE_TARGET|SERVO_OUTPUT_RAW|ACTUATOR_OUTPUT_STATUS|VFR_HUD"]
    assert al.flush() == []  # the last cycle was still waiting for a control message
    assert al.stats.stale_control == 20


def test_ardupilot_stream_attitude_euler_and_vfr_hud_throttle():
    mav = mavgen.encoder()
    al = MavlinkAligner()
    out = []
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 128, 0, 4, 3).pack(mav)
    for m in mavgen.parse(hb):
        al.update(m, 0.0)
    for k in range(30):
        roll, pitch, yaw = 0.1, -0.05, 1.0 + 0.01 * k
        bufs = (
            mavlink.MAVLink_attitude_message(500 * k + 10, roll, pitch, yaw, 0.0, 0.0, 0.01).pack(mav),
            mavlink.MAVLink_vfr_hud_message(0, 0, 57, 45, 10.0, 0.0).pack(mav),
            mavlink.MAVLink_local_position_ned_message(500 * k + 100, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0).pack(mav),
        )
        for buf in bufs:
            for m in mavgen.parse(buf):
                out += al.update(m, 0.5 * k)
    arr = SampleArrays.from_samples(out).validate()
    assert len(arr) == 30
    np.testing.assert_allclose(arr.thrust, 0.45)
    np.testing.assert_allclose(arr.q_nb[3], quat_from_euler(0.1, -0.05, 1.03), atol=1e-7)
    assert np.isnan(arr.rate_sp_frd_rad_s).all() and np.isnan(arr.motors).all()
    assert al.armed is True


def test_bad_data_messages_are_counted(clean_pairs):
    class Bad:
        def get_type(self):
            return "BAD_DATA"

    al = MavlinkAligner()
    feed(al, clean_pairs[:50] + [(clean_pairs[50][0], Bad())] + clean_pairs[50:])
    assert al.stats.bad_data == 1


def test_rows_fast_path_equals_samples(clean_pairs):
    al = MavlinkAligner()
    samples = SampleArrays.from_samples(feed(al, clean_pairs))
    fast = MavlinkAligner(make_samples=False)
    assert feed(fast, clean_pairs) == []
    a = rows_to_arrays(fast.rows)
    for name in ("t_s", "t_boot_s", "pos_ned_m", "q_nb", "thrust", "motors", "segment", "att_t_boot_s"):
        np.testing.assert_array_equal(a[name], getattr(samples, name))
    assert al.flush() == []


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    drops=st.lists(st.integers(0, 999), max_size=60),
    swaps=st.lists(st.integers(0, 998), max_size=30),
    dups=st.lists(st.integers(0, 999), max_size=30),
)
def test_damaged_streams_never_crash_and_stay_valid(clean_pairs, drops, swaps, dups):
    pairs = list(clean_pairs[:1000])
    for i in swaps:
        pairs[i], pairs[i + 1] = pairs[i + 1], pairs[i]
    for i in dups:
        pairs.insert(i, pairs[i])
    drop = set(drops)
    pairs = [p for i, p in enumerate(pairs) if i not in drop]
    al = MavlinkAligner()
    samples = feed(al, pairs)
    if samples:
        SampleArrays.from_samples(samples).validate()  # increasing vehicle time within each segment
    assert al.stats.samples == len(samples)


def test_a_lone_packet_on_another_clock_is_an_outlier_not_a_reboot():
    # one LOCAL_POSITION_NED a second with time_boot_ms = 0 (damaged, or injected with a valid CRC)
    pairs = mavgen.messages(mavgen.px4_stream(400))
    spoofed, n_pos = [], 0
    for t, m in pairs:
        spoofed.append((t, m))
        n_pos += m.get_type() == "LOCAL_POSITION_NED"
        if m.get_type() == "LOCAL_POSITION_NED" and n_pos % 50 == 0:
            fake = mavlink.MAVLink_local_position_ned_message(0, m.x, m.y, m.z, m.vx, m.vy, m.vz)
            fake._header = m._header
            spoofed.append((t + 1e-4, fake))
    n_fake = len(spoofed) - len(pairs)
    assert n_fake >= 5
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, spoofed) + al.flush()).validate()
    # the last one is still unconfirmed when the stream ends: flush counts it
    assert al.stats.clock_resets == 0 and al.stats.clock_outliers == n_fake
    assert len(np.unique(arr.segment)) == 1 and len(arr) == 400  # nothing of the vehicle's stream is lost


def test_a_reboot_is_confirmed_by_the_packets_after_it():
    first = mavgen.messages(mavgen.px4_stream(200, boot_ms0=60_000))
    second = mavgen.messages(mavgen.px4_stream(200, boot_ms0=2_000, seed=1))
    shift = first[-1][0] - second[0][0] + 1.0
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, first + [(t + shift, m) for t, m in second])).validate()
    assert al.stats.clock_resets == 1 and al.stats.clock_outliers == 0
    # the new clock's first position packet waits for the next one to confirm it, and is not scored
    after = arr.t_boot_s[arr.segment == arr.segment[-1]]
    assert after[0] == pytest.approx(2.008 + 0.020, abs=1e-6)


@pytest.mark.parametrize("boot_ms0", [4_292_000, 9_000_000], ids=["wraps in flight", "wrapped before"])
def test_servo_output_raw_32_bit_clock_wrap_keeps_the_motors(boot_ms0):
    """SERVO_OUTPUT_RAW.time_usec is uint32 (wraps at 4294.97 s of uptime): the motor outputs
    must still pair with the positions after the wrap, and when the log starts after one."""
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, mavgen.messages(mavgen.px4_stream(400, boot_ms0=boot_ms0)))).validate()
    assert len(arr.t_s) == 400 and al.stats.segments == 1
    assert np.isfinite(arr.motors[1:]).all()
    np.testing.assert_allclose(arr.motors[1:], np.round(1000 * arr.thrust[:-1]).repeat(4).reshape(-1, 4) / 1000, atol=1.5e-3)


def test_an_implausible_sample_is_dropped_counted_and_splits_the_segment_live_and_in_replay(clean_pairs, tmp_path):
    """A CRC-valid LOCAL_POSITION_NED with a velocity no multicopter has (1000 m/s): the aligner that
    live and tlog replay share drops that sample and starts a new segment after it; the log reader
    counts and notes it as it does for a damaged ULog or DataFlash sample."""
    from skydrift.alignment.logs import read_log

    mav = mavgen.encoder()
    bad_ms = 5008 + 20 * 50
    pairs = []
    for t, m in clean_pairs:
        if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == bad_ms:
            m = mavgen.parse(mavlink.MAVLink_local_position_ned_message(bad_ms, m.x, m.y, m.z, 1000.0, m.vy, m.vz).pack(mav))[0]
        pairs.append((t, m))
    al = MavlinkAligner()
    arr = SampleArrays.from_samples(feed(al, pairs)).validate()
    assert al.stats.implausible == 1 and len(arr) == 399
    assert bad_ms * 1e-3 not in set(np.round(arr.t_boot_s, 6))
    assert al.stats.segments == 2 and int(np.argmax(arr.segment)) == 50  # the sample after the dropped one
    # the same packets in a tlog, read as a log
    stream = [(a, raw, kind) for a, raw, kind in mavgen.px4_stream(400)]
    out = []
    for a, raw, kind in stream:
        if kind == "LOCAL_POSITION_NED":
            m = mavgen.parse(raw)[0]
            if m.time_boot_ms == bad_ms:
                raw = mavlink.MAVLink_local_position_ned_message(bad_ms, m.x, m.y, m.z, 1000.0, m.vy, m.vz).pack(mavgen.encoder())
        out.append((a, raw, kind))
    ld = read_log(mavgen.write_tlog(tmp_path / "implausible.tlog", out))
    assert ld.stats["implausible"] == 1 and ld.stats["implausible_samples"] == 1
    assert "1 samples with physically impossible values dropped" in ld.notes


def test_the_per_sample_plausibility_check_is_the_array_check():
    from hypothesis import given as _given

    from skydrift.alignment.plausible import plausible_mask, plausible_state

    edge = st.sampled_from([0.0, 1.0, -1.0, 99.9, 100.0, 299.9, 300.0, 1e5, -1e5, 99_999.0, 1.4999, 1.5, -0.5, -0.4999,
                            float("nan"), float("inf")])

    @_given(st.lists(edge, min_size=14, max_size=14), st.floats(0.998, 1.002))
    @settings(max_examples=300, deadline=None)
    def check(v, qn):
        q = np.array([0.6, 0.0, 0.8, 0.0]) * qn
        pos, vel, omega, thrust = v[0:3], v[3:6], v[6:9], v[9]
        arrays = SampleArrays(t_s=np.array([0.0]), pos_ned_m=np.array([pos]), vel_ned_m_s=np.array([vel]), q_nb=np.array([q]),
                              omega_frd_rad_s=np.array([omega]), thrust=np.array([thrust]))
        assert bool(plausible_mask(arrays)[0]) == plausible_state(tuple(pos), tuple(vel), tuple(q), tuple(omega), thrust)

    check()


def test_an_attitude_names_no_vehicle_component_a_heartbeat_or_state_message_does():
    """A gimbal or companion computer of the vehicle (same system id) sends ATTITUDE too: before the
    autopilot's HEARTBEAT or first state message no attitude is used (counted ``other_source``),
    and the component locked is the autopilot's, whose messages then all pass."""
    autopilot, gimbal = mavgen.encoder(), mavlink.MAVLink(None, srcSystem=1, srcComponent=154)
    al = MavlinkAligner()
    for m in mavgen.parse(mavlink.MAVLink_attitude_message(900, 0.1, 0, 0, 0, 0, 0).pack(gimbal)):
        al.update(m, 0.0)
    assert al.stats.other_source == 1 and al.locked_sysid is None
    for m in mavgen.parse(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(autopilot)):
        al.update(m, 0.01)
    assert al.locked_sysid == 1
    for m in mavgen.parse(mavlink.MAVLink_attitude_message(1000, 0.1, 0, 0, 0, 0, 0).pack(gimbal)):
        al.update(m, 0.02)
    assert al.stats.other_source == 2
    # known beforehand (a live monitor's vehicle, from its heartbeat): the gimbal is never used
    al2 = MavlinkAligner(sysid=1, compid=1)
    for m in mavgen.parse(mavlink.MAVLink_attitude_message(900, 0.1, 0, 0, 0, 0, 0).pack(gimbal)):
        al2.update(m, 0.0)
    assert al2.stats.other_source == 1
