"""Monitor: streaming warnings equal the batch detector, per-vehicle routing, link loss, reboot, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from monitor_streams import T0_UNIX_S, batch_reference, decode, encode_flight
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.live.monitor import Monitor
from skydrift.alignment.airborne import SETTLE_S
from skydrift.live.sinks import BaseSink, CallbackSink


class Recorder(BaseSink):
    def __init__(self):
        self.warnings, self.events = [], []

    def on_warning(self, w):
        self.warnings.append(w)

    def on_event(self, kind, sysid, text):
        self.events.append((kind, sysid, text))


def batch_warning_times(msgs, profile, sysid=None):
    """Reference warning times: what `analyze` computes on the same messages."""
    return [w.t_s for w in batch_reference(msgs, profile, sysid)[0]]


def run(monitor, msgs):
    out = []
    for m, t in msgs:
        out += monitor.update(m, t)
    return out


def test_streaming_warnings_equal_batch_detector(profile, drift_flight):
    msgs = decode(encode_flight(drift_flight))
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    warnings = run(mon, msgs)
    ref, scored = batch_reference(msgs, profile)
    assert ref, "the drifting flight must cause a warning in the batch reference"
    live = [w.event.t_s for w in warnings]
    # replay scores up to the end of the data, as live does: the same warnings, nothing extra
    assert live == pytest.approx([w.t_s for w in ref], abs=1e-9)
    assert [w.event.t_boot_s for w in warnings] == pytest.approx([w.t_boot_s for w in ref], abs=1e-9)
    assert [w.event.sd for w in warnings] == pytest.approx([w.sd for w in ref], rel=1e-12)
    assert [w.event.t_s for w in rec.warnings] == live
    st = mon.stats
    # scored: everything after the first SETTLE_S of the (airborne) flight
    n_settle = int(np.sum(drift_flight.t_s < drift_flight.t_s[0] + SETTLE_S))
    assert st.samples == len(drift_flight) - n_settle
    assert st.vehicles[1]["skipped_ground"] == n_settle
    d = warnings[0].to_dict()
    assert d["sysid"] == 1 and {"t_s", "sd", "threshold"} <= set(d)
    # the test that fired beyond its level: the CUSUM beyond h, or the excess beyond its limit
    assert (d["statistic"] > d["limit"]) if d["trigger"] == "cusum" else (d["trigger"] == "limit" and d["excess"] > d["excess_limit"])


def interleave(*streams):
    allp = [p for s in streams for p in s]
    allp.sort(key=lambda p: p[0])  # stable: within one instant each vehicle keeps its order
    return allp


def test_several_vehicles_one_detector_each(profile, nominal_flight, drift_flight):
    shift_s = 1.5
    drift_alone = decode(encode_flight(drift_flight, sysid=2, t0_unix_s=T0_UNIX_S + shift_s))
    ref_w, scored = batch_reference(drift_alone, profile)
    ref = [w.t_s for w in ref_w]
    assert ref
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb_gcs = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs)
    stream = interleave(
        [(T0_UNIX_S, hb_gcs)],
        encode_flight(nominal_flight, sysid=1),
        encode_flight(drift_flight, sysid=2, t0_unix_s=T0_UNIX_S + shift_s),
        encode_flight(nominal_flight, sysid=3, t0_unix_s=T0_UNIX_S + 0.01),
    )
    msgs = decode(stream)
    mon = Monitor(profile, clock=lambda: T0_UNIX_S)
    warnings = run(mon, msgs)
    assert sorted(mon.vehicle_ids) == [1, 2, 3]  # the GCS got no pipeline
    st = mon.stats
    assert st.ignored_messages == 1
    for sid in (1, 2, 3):
        assert st.vehicles[sid]["samples"] + st.vehicles[sid]["skipped_ground"] == len(nominal_flight)
    # sysid 2 started 1.5 s after the first message: its t_s is on the monitor clock.
    w2 = [w.event.t_s for w in warnings if w.sysid == 2 and w.event.t_s <= scored.t_s[-1] + shift_s]
    assert w2 == pytest.approx([t + shift_s for t in ref], abs=1e-6)
    # the same nominal flight gives the same result on vehicles 1 and 3 (shifted by 10 ms)
    w1 = [w.event.t_s for w in warnings if w.sysid == 1]
    w3 = [w.event.t_s for w in warnings if w.sysid == 3]
    assert w3 == pytest.approx([t + 0.01 for t in w1], abs=1e-6)
    assert mon.detector(1) is not mon.detector(2)


def test_selected_vehicles_only(profile, nominal_flight, drift_flight):
    stream = interleave(encode_flight(nominal_flight, sysid=1), encode_flight(drift_flight, sysid=2))
    mon = Monitor(profile, vehicles=[2], clock=lambda: T0_UNIX_S)
    run(mon, decode(stream))
    assert mon.vehicle_ids == [2]
    assert mon.stats.ignored_messages == len(stream) // 2


def test_link_loss_gap_and_resume(profile, nominal_flight):
    msgs = decode(encode_flight(nominal_flight))
    # drop 5 s of the stream (a link outage), keep the clock of both sides running
    t = np.array([t for _, t in msgs])
    keep = (t < T0_UNIX_S + 10.0) | (t >= T0_UNIX_S + 15.0)
    kept = [m for m, k in zip(msgs, keep) if k]
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], link_timeout_s=2.0, clock=lambda: T0_UNIX_S)
    for m, ta in kept:
        if ta >= T0_UNIX_S + 15.0 and not mon.stats.vehicles[1]["link_losses"]:
            mon.check(T0_UNIX_S + 12.5)  # the loop's periodic check during the outage
        mon.update(m, ta)
    kinds = [k for k, _, _ in rec.events]
    assert "link_lost" in kinds and "link_resumed" in kinds
    v = mon.stats.vehicles[1]
    assert v["link_losses"] == 1
    assert v["gaps_s"] and v["gaps_s"][0] == pytest.approx(5.0, abs=0.05)
    assert v["samples"] + v["skipped_ground"] == sum(1 for m, _ in kept if m.get_type() == "LOCAL_POSITION_NED")
    assert mon.aligner(1).stats.gaps >= 1  # the aligner started a new segment: the gap is not bridged
    assert mon.stats.errors == 0


def test_reboot_clock_reset(profile, nominal_flight):
    first = encode_flight(nominal_flight.slice(0, 500), boot_offset_s=100.0)
    second = encode_flight(nominal_flight.slice(500, 1000), boot_offset_s=-nominal_flight.t_s[500] + 2.0)
    msgs = decode(first + second)
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    run(mon, msgs)
    mon.check(msgs[-1][1])  # the loop's periodic housekeeping reports it
    v = mon.stats.vehicles[1]
    assert v["reboots"] == 1
    assert any(k == "reboot" for k, _, _ in rec.events)
    assert mon.aligner(1).stats.clock_resets == 1
    assert v["samples"] + v["skipped_ground"] >= 990 and mon.stats.errors == 0


def test_bad_input_is_counted_not_fatal(profile, nominal_flight):
    msgs = decode(encode_flight(nominal_flight.slice(0, 600)))
    rng = np.random.default_rng(0)
    mangled = []
    for i, (m, t) in enumerate(msgs):
        mangled.append((m, t))
        if i % 17 == 0:
            mangled.append((m, t))  # duplicate
    # a few swapped neighbours (reordering)
    for i in rng.choice(len(mangled) - 1, 20, replace=False):
        mangled[i], mangled[i + 1] = mangled[i + 1], mangled[i]
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    nan_pos = decode([(msgs[-1][1], mavlink2.MAVLink_local_position_ned_message(999_000, math.nan, 0, 0, 0, 0, 0).pack(enc))])
    mangled += nan_pos

    class Broken:
        def update(self, msg, t):
            raise RuntimeError("boom")

    mon = Monitor(profile, airborne_only=False, clock=lambda: T0_UNIX_S)
    run(mon, mangled)
    al = mon.aligner(1).stats
    assert al.duplicates > 0 and al.non_finite == 1
    assert mon.stats.samples > 500
    # an aligner that raises on everything: counted, never propagated
    mon2 = Monitor(profile, aligner_factory=lambda sid, t0, compid: Broken(), clock=lambda: T0_UNIX_S)
    run(mon2, msgs[:50])
    assert mon2.stats.errors == 50 and mon2.stats.samples == 0


def test_failing_sink_does_not_stop_the_others(profile, drift_flight):
    msgs = decode(encode_flight(drift_flight))
    got = []

    def bad(w):
        raise OSError("disk full")

    mon = Monitor(profile, sinks=[CallbackSink(bad), CallbackSink(got.append)], clock=lambda: T0_UNIX_S)
    warnings = run(mon, msgs)
    assert warnings and got == warnings
    assert mon.stats.errors == len(warnings)


def test_missing_streams_reported(profile, nominal_flight):
    pk = encode_flight(nominal_flight.slice(0, 300))
    msgs = [(m, t) for m, t in decode(pk) if m.get_type() != "ATTITUDE_TARGET"]
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], startup_grace_s=3.0, clock=lambda: T0_UNIX_S)
    run(mon, msgs)
    mon.check(msgs[-1][1])
    ev = [text for k, _, text in rec.events if k == "missing_streams"]
    assert len(ev) == 1 and "ATTITUDE_TARGET" in ev[0] and "found:" in ev[0]
    assert mon.stats.samples == 0
    assert "ATTITUDE_TARGET" in mon.vehicle_status()[0]["notes"]


def test_profile_mismatch_is_a_loud_not_scored_status(profile, nominal_flight):
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3).pack(enc)
    stream = encode_flight(nominal_flight.slice(0, 200))[1:]  # without its quadrotor HEARTBEAT
    msgs = decode([(T0_UNIX_S, hb)] + stream)
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    run(mon, msgs)
    ev = [text for k, _, text in rec.events if k == "not_scored"]
    assert ev and "fixed_wing" in ev[0]
    assert mon.stats.samples == 0
    row = mon.vehicle_status()[0]
    assert row["state"] == "NOT SCORED" and "fixed_wing" in row["not_scored_reason"]



def test_a_vehicle_of_another_autopilot_is_not_scored(profile, nominal_flight):
    from dataclasses import replace

    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4,
                                            3).pack(enc)
    px4_stream = encode_flight(nominal_flight.slice(0, 200))
    px4 = replace(profile, autopilot="px4")
    # the same stream with its own (PX4) HEARTBEAT is scored by the PX4 profile ...
    mon = Monitor(px4, sinks=[Recorder()], clock=lambda: T0_UNIX_S)
    run(mon, decode(px4_stream))
    assert mon.stats.samples > 0 and mon.vehicle_status()[0]["not_scored_reason"] is None
    # ... and refused, loudly, when an ArduPilot autopilot sends it
    rec = Recorder()
    mon = Monitor(px4, sinks=[rec], clock=lambda: T0_UNIX_S)
    run(mon, decode([(T0_UNIX_S, hb)] + px4_stream[1:]))
    row = mon.vehicle_status()[0]
    assert mon.stats.samples == 0 and row["state"] == "NOT SCORED"
    assert "calibrated on px4 flights but the stream is from ardupilot" in row["not_scored_reason"]
    assert [text for k, _, text in rec.events if k == "not_scored"] == [row["not_scored_reason"]]

def test_latency_is_measured_from_arrival(profile, nominal_flight):
    msgs = decode(encode_flight(nominal_flight.slice(0, 200)))
    ticks = iter(np.arange(len(msgs) * 4) * 0.0)
    mon = Monitor(profile, airborne_only=False, clock=lambda: msgs[-1][1] + 0.010 + next(ticks))
    run(mon, msgs)
    lat = mon.latencies_s()
    assert lat.size == mon.stats.samples == 200
    # every sample completed at its LOCAL_POSITION_NED arrival; the fake clock says "now = last + 10 ms"
    t_pos = np.array([t for m, t in msgs if m.get_type() == "LOCAL_POSITION_NED"])
    np.testing.assert_allclose(lat, msgs[-1][1] + 0.010 - t_pos, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_airborne_gate_equals_the_log_rule_sample_by_sample(seed):
    """One rule, two faces: the streaming gate scores exactly what the batch mask scores, and
    starts a new stretch exactly where ``SampleArrays.select`` starts a new segment."""
    from skydrift.alignment.airborne import AirborneGate, airborne_mask
    from skydrift.samples import SampleArrays

    rng = np.random.default_rng(seed)
    n = 3000
    t = 100.0 + np.arange(n) * 0.02
    t[2000:] -= 50.0  # a reboot: the vehicle clock goes back mid-flight
    # landed state reported from sample 200 on (thrust rule before), with random take-offs / landings
    in_air = np.repeat(rng.integers(0, 2, n // 150), 150)
    in_air[:200] = -1
    thrust = np.where(rng.random(n) < 0.7, 0.5, 0.05)
    armed = np.where(rng.random(n) < 0.05, 0, 1).astype(np.int64)
    gate = AirborneGate(settle_s=1.0)
    stretch = [gate.update(t[i], thrust[i], int(in_air[i]), int(armed[i])) for i in range(n)]
    live = np.array([s is not None for s in stretch])
    batch, _ = airborne_mask(t, thrust, in_air, armed, settle_s=1.0)
    assert batch.any() and (~batch).any()
    np.testing.assert_array_equal(live, batch)
    arr = SampleArrays(t_s=np.arange(n) * 0.02, pos_ned_m=np.zeros((n, 3)), vel_ned_m_s=np.zeros((n, 3)),
                       q_nb=np.tile([1.0, 0, 0, 0], (n, 1)), omega_frd_rad_s=np.zeros((n, 3)), thrust=thrust)
    sel = arr.select(batch)
    live_stretch = np.array([s for s in stretch if s is not None])
    np.testing.assert_array_equal(np.diff(sel.segment) != 0, np.diff(live_stretch) != 0)
    assert gate.n_skipped == int((~live).sum())


def test_airborne_settling_is_on_the_vehicle_clock_not_the_arrival_clock(profile, nominal_flight):
    """The same flight replayed 20x faster skips exactly the same samples (the settling is 3 s of
    vehicle time, not of arrival time)."""
    msgs = decode(encode_flight(nominal_flight.slice(0, 800)))
    skipped = []
    for speed in (1.0, 20.0):
        mon = Monitor(profile, clock=lambda: T0_UNIX_S)
        for m, t in msgs:
            mon.update(m, T0_UNIX_S + (t - T0_UNIX_S) / speed)
        skipped.append(mon.stats.vehicles[1]["skipped_ground"])
    n_settle = int(np.sum(nominal_flight.t_s[:800] < nominal_flight.t_s[0] + SETTLE_S))
    assert skipped == [n_settle, n_settle]


def test_latency_record_keeps_the_most_recent(profile, nominal_flight, monkeypatch):
    import skydrift.live.monitor as monitor_mod

    monkeypatch.setattr(monitor_mod, "_MAX_LATENCIES", 50)
    msgs = decode(encode_flight(nominal_flight.slice(0, 120)))
    now = [0.0]
    mon = Monitor(profile, airborne_only=False, clock=lambda: now[0])
    for m, t in msgs:
        now[0] = t + (0.5 if m.get_type() == "LOCAL_POSITION_NED" and len(mon.latencies_s()) >= 50 else 0.001)
        mon.update(m, t)
    lat = mon.latencies_s()
    assert lat.size == 50 and mon.stats.samples == 120
    # the last 70 samples (0.5 s each) overwrote the first ones
    assert np.all(lat == pytest.approx(0.5))
    assert mon.recent_latency_p99_ms(10) == pytest.approx(500.0)


def test_long_sessions_do_not_accumulate_aligner_history(profile, nominal_flight):
    msgs = decode(encode_flight(nominal_flight.slice(0, 400)))
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    est = [decode([(t, mavlink2.MAVLink_estimator_status_message(int(1e6 * (t - T0_UNIX_S)) + 100_000_000, 0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1).pack(enc))])[0]
           for t in sorted({t for _, t in msgs})[::5]]
    stream = sorted(msgs + est, key=lambda x: x[1])
    mon = Monitor(profile, airborne_only=False, clock=lambda: T0_UNIX_S)
    collected = 0
    for i, (m, t) in enumerate(stream):
        mon.update(m, t)
        if i % 100 == 0:
            collected += len(mon.aligner(1).estimator_ratios[0])
            mon.check(t)
    assert collected > 0  # the aligner did collect them between two checks
    mon.check(stream[-1][1])
    al = mon.aligner(1)
    assert al.rows == [] and al.estimator_ratios[0] == [] and al.estimator_ratios[1] == []
    assert mon.stats.samples == 400


@pytest.fixture(scope="module")
def px4_log_and_messages(tmp_path_factory):
    """The 26 s PX4 SITL hover in tests/data: its aligned samples and its messages with arrival times."""
    import lzma
    from pathlib import Path

    from pymavlink import mavutil

    from skydrift.alignment.logs import read_log

    src = Path(__file__).resolve().parents[2] / "data" / "hover_nominal_01_first26s.tlog.xz"
    raw = tmp_path_factory.mktemp("px4") / "hover.tlog"
    raw.write_bytes(lzma.decompress(src.read_bytes()))
    mf = mavutil.mavlink_connection(str(raw), dialect="ardupilotmega")
    msgs = []
    while (m := mf.recv_msg()) is not None:
        msgs.append((m, m._timestamp))
    mf.close()
    return read_log(src), msgs


def test_groups_whose_streams_are_missing_are_reported_absent_live_as_in_replay(px4_log_and_messages):
    from dataclasses import replace

    from skydrift.calibration import calibrate
    from skydrift.detector import StabilityDriftDetector

    ld, msgs = px4_log_and_messages
    prof = calibrate([ld.samples])
    assert {"specific_force", "angular_rate"} <= set(prof.evidence.group_names)
    reports = {}
    for drop in ((), ("SCALED_IMU", "HIGHRES_IMU")):
        rec = Recorder()
        mon = Monitor(prof, sinks=[rec], clock=lambda: msgs[0][1])
        run(mon, [(m, t) for m, t in msgs if m.get_type() not in drop])
        mon.check(msgs[-1][1])
        assert mon.stats.samples > prof.window_samples
        reports[drop] = ([text for k, _, text in rec.events if k == "absent_groups"], mon.stats.vehicles[1]["absent_groups"],
                         mon.vehicle_status()[0]["notes"])
    assert reports[()] == ([], [], "")
    texts, absent, notes = reports[("SCALED_IMU", "HIGHRES_IMU")]
    assert absent == ["angular_rate", "specific_force"]
    assert len(texts) == 1 and "specific_force (accelerometer: SCALED_IMU" in texts[0] and "angular_rate (gyroscope" in texts[0]
    assert "not scored: angular_rate,specific_force" in notes
    # the batch detector (analyze) names the same groups on the same flight without its IMU
    nan3 = np.full_like(ld.samples.accel_frd_m_s2, np.nan)
    no_imu = replace(ld.samples, accel_frd_m_s2=nan3, gyro_frd_rad_s=nan3)
    assert list(StabilityDriftDetector(prof).run(no_imu).absent_groups) == absent


def test_status_rows_carry_what_the_rule_decides_on(px4_log_and_messages):
    from skydrift.calibration import calibrate

    ld, msgs = px4_log_and_messages
    prof = calibrate([ld.samples])
    mon = Monitor(prof, clock=lambda: msgs[0][1])
    run(mon, msgs)
    row = mon.vehicle_status()[0]
    det = mon._vehicles[1].detector
    assert row["rule"] == "default" and math.isfinite(row["alarm_ratio"])
    # the test nearest to firing, with its own value and level: their ratio is the alarm ratio
    test, value, level, ratio = det.deciding
    assert (row["test"], row["statistic"], row["limit"], row["alarm_ratio"]) == (test, value, level, ratio)
    assert row["alarm_ratio"] == det.alarm_ratio == pytest.approx(row["statistic"] / row["limit"])
    assert test in ("cusum", "limit")
    if test == "cusum":
        assert level == prof.evidence.alarm.h and value == det.statistic
    else:
        assert level == prof.evidence.z_limit and value == det.raw_excess
    assert row["sd"] == det.sd and row["threshold"] == prof.threshold  # the paper rule's numbers stay beside them
    # the clocks of the last scored sample: the replay's last airborne sample
    last = ld.samples.t_boot_s[np.isfinite(ld.samples.t_boot_s)]
    assert row["t_boot_s"] <= last.max() and row["t_boot_s"] > last.max() - 60.0 and row["t_s"] > 0


def test_a_warning_names_the_same_segment_live_and_in_replay(profile, drift_flight):
    """Segments are numbered 0, 1, ... over the scored stretches in both paths: a warning after a
    link outage is in segment 1 live as in the replay of the same messages (before: 0 or 2**32 + 1
    live, a number that counted the dropped ground run in replay)."""
    msgs = decode(encode_flight(drift_flight))
    t = np.array([ta for _, ta in msgs])
    kept = [(m, ta) for m, ta in msgs if not (T0_UNIX_S + 6.0 <= ta < T0_UNIX_S + 8.0)]  # an outage before the drift
    mon = Monitor(profile, clock=lambda: T0_UNIX_S)
    live = run(mon, kept) + mon.flush()
    ref, air = batch_reference(kept, profile)
    assert ref and len(np.unique(air.segment)) == 2 and air.segment[0] == 0
    assert [w.event.t_s for w in live] == pytest.approx([w.t_s for w in ref], abs=1e-9)
    assert [w.event.segment for w in live] == [w.segment for w in ref] == [1] * len(ref)
    assert t.size > len(kept)


def test_an_imu_stream_that_starts_late_is_reported_then_withdrawn_and_scored_as_in_replay(px4_log_and_messages):
    from skydrift.alignment.logs import read_log  # noqa: F401 - the fixture read the log
    from skydrift.calibration import calibrate

    ld, msgs = px4_log_and_messages
    prof = calibrate([ld.samples])
    t_air = ld.samples.t_s[0] + msgs[0][1]  # arrival time of the first scored sample
    late = [(m, t) for m, t in msgs if not (m.get_type() in ("SCALED_IMU", "HIGHRES_IMU") and t < t_air + 3.0)]
    rec = Recorder()
    mon = Monitor(prof, sinks=[rec], clock=lambda: msgs[0][1])
    next_check = msgs[0][1]
    for m, t in late:
        mon.update(m, t)
        if t >= next_check:
            mon.check(t)
            next_check = t + 0.25
    mon.flush()
    mon.check(late[-1][1])
    kinds = [(k, text) for k, _, text in rec.events if k in ("absent_groups", "groups_present")]
    assert [k for k, _ in kinds] == ["absent_groups", "groups_present"], kinds
    assert "specific_force" in kinds[0][1] and "specific_force" in kinds[1][1]
    assert mon.stats.vehicles[1]["absent_groups"] == []
    det = mon._vehicles[1].detector
    assert det.absent_groups == ()
