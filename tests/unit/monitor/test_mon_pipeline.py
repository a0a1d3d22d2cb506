"""One pipeline for replay and live: the user-visible defects of issue 10, each pinned by a test.

Replay here is the real ``skydrift analyze`` path (the stream written as a .tlog, ``read_log``,
the batch detector); live is the ``Monitor`` fed the same messages with arrival times of a
replay at ``speed`` x (no UDP: the arrival clock is all the speed changes).
"""

from __future__ import annotations

import json
import struct
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from monitor_streams import T0_UNIX_S, decode, encode_flight
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from typer.testing import CliRunner

from skydrift.alignment.airborne import SETTLE_S
from skydrift.alignment.logs import read_log
from skydrift.cli import app
from skydrift.detector import StabilityDriftDetector
from skydrift.live.monitor import Monitor
from skydrift.live.sinks import BaseSink
from skydrift.samples import SampleArrays


class Recorder(BaseSink):
    def __init__(self):
        self.warnings, self.events, self.snapshots = [], [], []

    def on_warning(self, w):
        self.warnings.append(w)

    def on_event(self, kind, sysid, text):
        self.events.append((kind, sysid, text))

    def on_status(self, snapshot):
        self.snapshots.append(snapshot)


def write_tlog(path, packets):
    with open(path, "wb") as f:
        for t, b in packets:
            f.write(struct.pack(">Q", int(round(t * 1e6))) + b)
    return path


def analyze_warnings(path, profile):
    data = read_log(path)
    return StabilityDriftDetector(profile).run(data.samples).warnings, data


def live_warnings(msgs, profile, speed):
    mon = Monitor(profile, clock=lambda: T0_UNIX_S)
    out = []
    for m, t in msgs:
        out += mon.update(m, T0_UNIX_S + (t - T0_UNIX_S) / speed)
    out += mon.flush()
    return out, mon


@pytest.fixture(scope="module")
def drift_stream(drift_flight, tmp_path_factory):
    packets = encode_flight(drift_flight)
    path = write_tlog(tmp_path_factory.mktemp("tlog") / "drift.tlog", packets)
    return packets, decode(packets), path


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(speed=st.one_of(st.sampled_from([1.0, 5.0, 20.0, 50.0]), st.floats(1.0, 50.0)))
def test_live_warnings_equal_analyze_at_any_replay_speed(profile, drift_stream, speed):
    """Same events at the same vehicle-clock times, SD and dominant group, whatever the speed
    (was: 37.60 s at 1x, 44.56 s at 5x, never at 20x)."""
    _, msgs, path = drift_stream
    ref, _ = analyze_warnings(path, profile)
    assert ref, "the drifting flight must warn in analyze"
    live, _ = live_warnings(msgs, profile, speed)
    assert [w.event.t_boot_s for w in live] == pytest.approx([w.t_boot_s for w in ref], abs=1e-9)
    assert [w.event.sd for w in live] == pytest.approx([w.sd for w in ref], rel=1e-12)
    assert [w.event.dominant for w in live] == [w.dominant for w in ref]


def test_a_fault_that_ends_the_flight_is_scored(profile, drift_flight, tmp_path):
    """The log ends 0.5 s after the warning of the full flight: replay still warns there (it
    used to drop the last 3 s of every airborne stretch), at the same time as live."""
    full, _ = analyze_warnings(write_tlog(tmp_path / "full.tlog", encode_flight(drift_flight)), profile)
    assert full
    t_end = full[0].t_s + 0.5
    cut = drift_flight.slice(0, int(np.searchsorted(drift_flight.t_s, t_end)))
    packets = encode_flight(cut)
    ref, data = analyze_warnings(write_tlog(tmp_path / "cut.tlog", packets), profile)
    assert data.samples.t_s[-1] == pytest.approx(data.all_samples.t_s[-1])  # scored to the end of the data
    assert [w.t_boot_s for w in ref] == pytest.approx([full[0].t_boot_s])
    live, _ = live_warnings(decode(packets), profile, 1.0)
    assert [w.event.t_boot_s for w in live] == pytest.approx([full[0].t_boot_s])
    res = CliRunner().invoke(app, ["analyze", str(tmp_path / "cut.tlog"), "-p", str(profile.save(tmp_path / "p.json")),
                                   "-o", str(tmp_path / "out"), "--no-figure", "--no-progress", "--fail-on-warning"])
    assert res.exit_code == 1, res.output


def _slow(flight: SampleArrays, step: int) -> SampleArrays:
    """Every ``step``-th sample: the same flight streamed at 1/step of the rate."""
    kw = {f: getattr(flight, f)[::step] for f in ("t_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s",
                                                    "thrust", "motors", "rate_sp_frd_rad_s")}
    return SampleArrays(**kw)


def test_a_slow_stream_is_not_scored_exit_2_not_a_quiet_zero(profile, drift_flight, tmp_path):
    """1 Hz against a 50 Hz profile: every interval exceeds max_gap_s, which used to give exit 0,
    0 transitions and 0 warnings.  Now: exit 2 and the reason, in the output and summary.json."""
    slow = _slow(drift_flight, 50)
    path = write_tlog(tmp_path / "slow.tlog", encode_flight(slow))
    prof = profile.save(tmp_path / "p.json")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["analyze", str(path), "-p", str(prof), "-o", str(out), "--no-progress", "--fail-on-warning"])
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert "not scored: LOCAL_POSITION_NED at 1.0 Hz, profile needs 50.0 Hz" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scored"] is False and summary["not_scored"][0]["reason"].startswith("not scored: LOCAL_POSITION_NED at 1.0 Hz")
    info = CliRunner().invoke(app, ["info", str(path), "-p", str(prof), "--json"])
    assert info.exit_code == 2
    got = json.loads(info.output)
    assert got["state_rate_hz"] == pytest.approx(1.0) and got["profile_can_score"] is False
    # the full-rate flight is scorable, says info
    ok = CliRunner().invoke(app, ["info", str(write_tlog(tmp_path / "ok.tlog", encode_flight(drift_flight))), "-p", str(prof), "--json"])
    assert ok.exit_code == 0 and json.loads(ok.output)["profile_can_score"] is True


def test_a_slow_stream_is_a_loud_repeated_status_live(profile, drift_flight):
    msgs = decode(encode_flight(_slow(drift_flight, 10)))  # 5 Hz
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    for m, t in msgs:
        mon.update(m, t)
        mon.check(t)
    said = [text for k, _, text in rec.events if k == "not_scored"]
    assert said and said[0].startswith("not scored: LOCAL_POSITION_NED at 5.0 Hz, profile needs 50.0 Hz")
    assert len(said) >= 3  # repeated while it lasts (the stream is 30 s long)
    assert mon.stats.samples == 0 and mon.stats.warnings == 0
    snap = mon.publish_status(msgs[-1][1])
    assert rec.snapshots[-1] is snap
    row = snap.vehicles[0]
    assert row["state"] == "NOT SCORED" and row["not_scored_reason"] == said[0]
    with pytest.raises(TypeError):
        snap.vehicles[0] = {}  # a snapshot is immutable (a tuple)


def _with_vehicle_type(packets, mav_type):
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(mav_type, mavlink2.MAV_AUTOPILOT_PX4, 0x81, 0, mavlink2.MAV_STATE_ACTIVE, 3)
    out = []
    for t, b in packets:
        msgid = b[7] | (b[8] << 8) | (b[9] << 16)
        out.append((t, hb.pack(enc) if msgid == 0 else b))
    return out


def test_analyze_checks_the_vehicle_type(profile, drift_flight, tmp_path):
    """A quadrotor profile on a fixed-wing log: exit 2 naming both (it used to run, exit 0)."""
    path = write_tlog(tmp_path / "plane.tlog", _with_vehicle_type(encode_flight(drift_flight), mavlink2.MAV_TYPE_FIXED_WING))
    assert read_log(path).vehicle_type == mavlink2.MAV_TYPE_FIXED_WING
    res = CliRunner().invoke(app, ["analyze", str(path), "-p", str(profile.save(tmp_path / "p.json")), "-o", str(tmp_path / "o"),
                                   "--no-progress"])
    assert res.exit_code == 2 and "fixed_wing" in " ".join(res.output.split())


def test_a_rogue_heartbeat_sent_first_does_not_capture_the_monitor(profile, drift_flight):
    """sysid 77 heartbeats before the vehicle: the monitor follows the autopilot that sends the
    state stream (sysid 1), reports 77 as also heard, and scores the vehicle as without 77."""
    enc = mavlink2.MAVLink(None, srcSystem=77, srcComponent=1)
    rogue = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0x81, 0, 4, 3)
    packets = encode_flight(drift_flight)
    stream = [(T0_UNIX_S - 0.5, rogue.pack(enc))] + packets + [(packets[-1][0], rogue.pack(enc))]
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], follow_one=True, clock=lambda: T0_UNIX_S)
    got = []
    for m, t in decode(stream):
        got += mon.update(m, t)
    base, _ = live_warnings(decode(packets), profile, 1.0)
    assert mon.vehicle_ids == [1] and 77 in mon.also_heard
    assert [w.event.t_boot_s for w in got] == pytest.approx([w.event.t_boot_s for w in base]) and got
    assert any(k == "also_heard" and sid == 77 for k, sid, _ in rec.events)


def test_a_second_source_with_the_vehicles_sysid_is_a_conflict_not_a_freeze(profile, drift_flight):
    """Another address sends the vehicle's sysid with another clock: reported once, its messages
    counted and dropped, the real vehicle's warnings unchanged (was: 0 warnings, 5,000 clock resets)."""
    real = decode(encode_flight(drift_flight))
    fake = decode(encode_flight(drift_flight.slice(0, 600), boot_offset_s=5000.0, t0_unix_s=T0_UNIX_S + 5.0))
    items = sorted([(m, t, ("10.0.0.1", 14550)) for m, t in real] + [(m, t, ("10.0.0.66", 9999)) for m, t in fake],
                   key=lambda x: x[1])
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    got = []
    for m, t, src in items:
        got += mon.update(m, t, src)
    base, _ = live_warnings(real, profile, 1.0)
    assert got and [w.event.t_boot_s for w in got] == pytest.approx([w.event.t_boot_s for w in base])
    conflicts = [text for k, _, text in rec.events if k == "conflict"]
    assert len(conflicts) == 1 and "10.0.0.66" in conflicts[0]
    assert mon.stats.vehicles[1]["conflicts"] == len(fake)
    assert mon.aligner(1).stats.clock_resets == 0


def test_a_vehicle_back_on_another_address_after_its_link_was_lost_is_scored_again(profile, drift_flight):
    """The vehicle's sender goes silent (link lost), then the same system id comes from another
    address (a new radio, a restarted router or ingest): scoring follows the new sender and the
    attack flight warns as it does alone (was: every later message a 'conflict', no warning)."""
    first = decode(encode_flight(drift_flight.slice(0, 400), boot_offset_s=3000.0))
    t_back = first[-1][1] + 6.0
    back = decode(encode_flight(drift_flight, boot_offset_s=100.0, t0_unix_s=t_back))
    old, new = ("10.0.0.1", 14550), ("10.0.0.1", 40001)
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S)
    got = []
    for m, t in first:
        got += mon.update(m, t, old)
    mon.check(first[-1][1] + 3.0)  # the run loop notices the silence
    got_back = []
    for m, t in back:
        got_back += mon.update(m, t, new)
    alone, _ = live_warnings(back, profile, 1.0)
    assert alone and [w.event.t_boot_s for w in got_back] == pytest.approx([w.event.t_boot_s for w in alone])
    kinds = [k for k, _, _ in rec.events]
    assert "source_changed" in kinds and "conflict" not in kinds
    changed = next(text for k, _, text in rec.events if k == "source_changed")
    assert "40001" in changed and "14550" in changed
    # from here on the old address is the second sender: a conflict while the new one is heard
    assert mon.update(first[5][0], back[-1][1] + 0.1, old) == [] and "conflict" in [k for k, _, _ in rec.events]


def test_no_pipeline_without_a_valid_autopilot_heartbeat(profile):
    """A flood of frames from 200 system ids that never send an autopilot heartbeat creates no
    vehicle (and so nothing is ever sent to them); memory stays bounded."""
    msgs = []
    for sid in range(1, 201):
        enc = mavlink2.MAVLink(None, srcSystem=sid, srcComponent=1)
        lp = mavlink2.MAVLink_local_position_ned_message(1000, 0, 0, 0, 0, 0, 0).pack(enc)
        gcs = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc)
        msgs += decode([(T0_UNIX_S, lp), (T0_UNIX_S, gcs if sid % 2 else lp)])
    mon = Monitor(profile, clock=lambda: T0_UNIX_S)
    for m, t in msgs:
        mon.update(m, t)
    assert mon.vehicle_ids == [] and mon.stats.samples == 0
    assert sum(len(q) for q in mon._pending.values()) <= 255 * 256  # bounded by the MAVLink id space


def test_a_waiting_vehicle_that_sends_heartbeats_is_not_taken_over_by_a_second_sender(profile, drift_flight):
    """An autopilot heard (heartbeats) but not yet followed (its state stream not started) is not
    silent: another address sending a state message with its system id is a conflict, not the
    vehicle back on a new address (was: the candidate's heartbeats did not count as link activity,
    the other sender was followed and every message of the real vehicle dropped as a conflict)."""
    real = decode(encode_flight(drift_flight))
    hb = next(m for m, _ in real if m.get_type() == "HEARTBEAT")
    t0 = real[0][1] - 10.0
    mine, rogue = ("10.0.0.1", 14550), ("10.6.6.6", 14550)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    fake_pos = [mavlink2.MAVLink(None).parse_buffer(
        mavlink2.MAVLink_local_position_ned_message(1000 + 500 * k, 0, 0, 0, 0, 0, 0).pack(enc))[0] for k in range(10)]
    items = [(hb, t0 + 0.5 * k, mine) for k in range(20)]  # 10 s of heartbeats, no state yet
    items += [(m, t0 + 4.25 + 0.5 * k, rogue) for k, m in enumerate(fake_pos)]
    items += [(m, t, mine) for m, t in real]
    items.sort(key=lambda x: x[1])
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S, follow_one=True)  # as the CLI runs it
    got = []
    for m, t, src in items:
        got += mon.update(m, t, src)
    kinds = [k for k, _, _ in rec.events]
    assert "source_changed" not in kinds and "conflict" in kinds, rec.events
    assert mon.stats.vehicles[1]["conflicts"] == len(fake_pos)
    alone, _ = live_warnings(real, profile, 1.0)
    assert alone and [w.event.t_boot_s for w in got] == pytest.approx([w.event.t_boot_s for w in alone])


def test_an_attitude_of_another_component_before_the_heartbeat_does_not_capture_the_vehicle(profile, drift_flight):
    """A gimbal or companion computer of the vehicle (same system id, component 154) sends an
    ATTITUDE before the autopilot's next heartbeat (the CLI's wait for a heartbeat consumed the
    first): the vehicle's pipeline follows the heartbeat's component (was: it locked onto the
    gimbal, scored nothing and said LOCAL_POSITION_NED was missing)."""
    real = decode(encode_flight(drift_flight))
    first_hb = next(i for i, (m, _) in enumerate(real) if m.get_type() == "HEARTBEAT")
    stream = real[:first_hb] + real[first_hb + 1:]
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=154)
    gimbal = mavlink2.MAVLink(None).parse_buffer(mavlink2.MAVLink_attitude_message(100000, 0, 0, 0, 0, 0, 0).pack(enc))[0]
    mon = Monitor(profile, clock=lambda: T0_UNIX_S)
    got = []
    for m, t in [(gimbal, stream[0][1] - 0.001)] + stream:
        got += mon.update(m, t)
    alone, _ = live_warnings(real, profile, 1.0)
    assert alone and [w.event.t_boot_s for w in got] == pytest.approx([w.event.t_boot_s for w in alone])
    assert mon.aligner(1).stats.other_source == 1


def test_an_autopilot_that_sends_no_state_stream_is_said_to_wait_with_the_way_out(profile, drift_flight):
    """Without --sysid nothing is requested of an autopilot before it sends its state stream; one
    that streams no position until asked waited in silence.  It is now said once, with the way out."""
    hb = next(m for m, _ in decode(encode_flight(drift_flight)) if m.get_type() == "HEARTBEAT")
    rec = Recorder()
    mon = Monitor(profile, sinks=[rec], clock=lambda: T0_UNIX_S, follow_one=True)
    for k in range(12):
        mon.update(hb, T0_UNIX_S + 0.5 * k)
        mon.check(T0_UNIX_S + 0.5 * k)
    waiting = [text for kind, _, text in rec.events if kind == "waiting"]
    assert len(waiting) == 1 and "--sysid 1" in waiting[0] and "LOCAL_POSITION_NED" in waiting[0], rec.events
    assert mon.vehicle_ids == []
    # its state stream comes, without the control stream: once followed, its streams are checked
    # after the grace time as any vehicle's (the wait is said with a flag of its own)
    t1 = T0_UNIX_S + 10.0
    stream = [(m, t1 + t - T0_UNIX_S) for m, t in decode(encode_flight(drift_flight)) if m.get_type() != "ATTITUDE_TARGET"]
    for m, t in stream[:400]:
        mon.update(m, t)
        mon.check(t)
    assert mon.vehicle_ids == [1]
    missing = [text for kind, _, text in rec.events if kind == "missing_streams"]
    assert len(missing) == 1 and "ATTITUDE_TARGET" in missing[0], rec.events
