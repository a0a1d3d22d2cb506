"""Fallback streams left undecoded: ``FastParser.parse(skip_ids=...)`` + ``Monitor.refused`` give the
monitor exactly what decoding every frame and ``Monitor.update`` give (a fleet worker's fast path)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.live.monitor import Monitor
from skydrift.telemetry.mavlink_frames import FastParser, RawFrame

from monitor_streams import encode_flight

SRC = ("127.0.0.1", 14550)


def _with_attitude(packets):
    """Each cycle's ATTITUDE_QUATERNION followed by an ATTITUDE (its fallback), and one ATTITUDE
    before the first quaternion (then the fallback is still fed)."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    first = True
    for t, b in packets:
        m = mavlink2.MAVLink(None).parse_buffer(b)[0]
        if m.get_type() == "ATTITUDE_QUATERNION":
            att = mavlink2.MAVLink_attitude_message(m.time_boot_ms, 0.01, -0.02, 0.3, m.rollspeed, m.pitchspeed, m.yawspeed).pack(enc)
            if first:
                out.append((t, att))
                first = False
            out.append((t, b))
            out.append((t, att))
        else:
            out.append((t, b))
    return out


def _stats(mon):
    d = mon.stats.to_dict()
    for k in ("latency_p50_ms", "latency_p99_ms", "latency_max_ms"):
        d.pop(k)
    return d


def test_refused_frames_left_undecoded_change_nothing(profile, short_drift_flight):
    packets = _with_attitude(encode_flight(short_drift_flight))
    clock = lambda: 0.0  # noqa: E731 - latency is not compared
    full, fast = Monitor(profile, clock=clock), Monitor(profile, clock=clock)
    p_full, p_fast = FastParser(), FastParser()
    warn_full, warn_fast, skipped = [], [], 0
    for t, b in packets:
        for m in p_full.parse(b, final=True):
            warn_full += full.update(m, t, SRC)
        for m in p_fast.parse(b, final=True, skip_ids=fast.refused_ids(1)):
            if type(m) is RawFrame:
                assert m.msgid == mavlink2.MAVLINK_MSG_ID_ATTITUDE and m.msgbuf == b and m.sysid == 1
                skipped += 1
                fast.refused(m, t, SRC)
            else:
                warn_fast += fast.update(m, t, SRC)
    n_att = sum(1 for _, b in packets if b[7] == mavlink2.MAVLINK_MSG_ID_ATTITUDE)
    assert skipped == n_att - 1  # all but the one before the first quaternion
    # ATTITUDE (its primary came) and VFR_HUD (ATTITUDE_TARGET came)
    assert fast.refused_ids(1) == frozenset({mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_VFR_HUD})
    assert _stats(fast) == _stats(full)
    assert [w.event.t_s for w in warn_fast] == [w.event.t_s for w in warn_full]
    assert warn_full, "the drift flight raises no warning: nothing compared"
    assert full.stats.vehicles[1]["messages"] == len(packets)


def test_refused_ids_is_empty_for_an_unknown_vehicle(profile):
    assert Monitor(profile).refused_ids(7) == frozenset()


def test_the_plain_monitor_path_leaves_refused_frames_undecoded_and_changes_nothing(profile, short_drift_flight):
    """``FastParser.skip_by_sysid`` = ``Monitor.refused_by_sysid`` (what ``live.run`` hands the link):
    the RawFrames fed to ``Monitor.update`` count as the decoded messages did; other vehicles' frames
    are decoded as before."""
    packets = _with_attitude(encode_flight(short_drift_flight))
    enc2 = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    other = mavlink2.MAVLink_attitude_message(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc2)  # vehicle 2: no pipeline
    clock = lambda: 0.0  # noqa: E731
    full, fast = Monitor(profile, clock=clock), Monitor(profile, clock=clock)
    p_full, p_fast = FastParser(), FastParser()
    p_fast.skip_by_sysid = fast.refused_by_sysid
    warn_full, warn_fast, raw = [], [], 0
    for t, b in packets:
        for m in p_full.parse(b + other, final=True):
            warn_full += full.update(m, t, SRC)
        for m in p_fast.parse(b + other, final=True):
            if type(m) is RawFrame:
                assert m.sysid == 1 and m.msgid == mavlink2.MAVLINK_MSG_ID_ATTITUDE
                raw += 1
            else:
                assert m.get_srcSystem() == 2 or m.get_type() != "ATTITUDE" or raw == 0
            warn_fast += fast.update(m, t, SRC)
    n_att = sum(1 for _, b in packets if b[7] == mavlink2.MAVLINK_MSG_ID_ATTITUDE)
    assert raw == n_att - 1
    assert fast.refused_by_sysid == {1: fast.refused_ids(1)}
    assert _stats(fast) == _stats(full)
    assert [w.event.t_s for w in warn_fast] == [w.event.t_s for w in warn_full] and warn_full
    fast.forget(1)
    assert fast.refused_by_sysid == {}
    fast.reset()
    assert fast.refused_by_sysid is p_fast.skip_by_sysid  # the link keeps reading the same dict


def test_a_read_fed_at_once_equals_its_messages_fed_one_by_one(profile, short_drift_flight):
    """``Monitor.update_record`` (a fleet worker feeds each record so) gives what ``update`` on each
    message gives: the same warnings and counters, through a link outage, a second sender using
    the same system id, and the refused fallback frames left undecoded."""
    reads: dict[float, bytes] = {}
    for t, b in _with_attitude(encode_flight(short_drift_flight)):
        reads[t] = reads.get(t, b"") + b  # one read per arrival time: a cycle's messages come together
    reads = sorted(reads.items())
    t_mid = reads[len(reads) // 2][0]
    reads = [(t, b) for t, b in reads if not t_mid <= t < t_mid + 3.0]  # a 3 s outage
    other = ("127.0.0.1", 14999)
    clock = lambda: 0.0  # noqa: E731 - latency is not compared
    one, rec = Monitor(profile, clock=clock), Monitor(profile, clock=clock)
    p_one, p_rec = FastParser(), FastParser()
    warn_one, warn_rec = [], []
    t_prev = reads[0][0]
    for k, (t, b) in enumerate(reads):
        if t - t_prev > 1.0:  # the run loop's checks go on while nothing arrives
            one.check(t_prev + 2.9)
            rec.check(t_prev + 2.9)
        t_prev = t
        src = other if k % 97 == 50 else SRC
        for m in p_one.parse(b, final=True, skip_ids=one.refused_ids(1)):
            warn_one += one.update(m, t, src)
        warn_rec += rec.update_record(1, p_rec.parse(b, final=True, skip_ids=rec.refused_ids(1)), t, src)
        if k % 10 == 0:
            one.check(t)
            rec.check(t)
    v = rec.stats.vehicles[1]
    assert v["conflicts"] > 0 and v["link_losses"] == 1 and len(v["gaps_s"]) == 1, v  # both paths were exercised
    assert _stats(rec) == _stats(one)
    assert [(w.event.t_s, w.event.t_boot_s) for w in warn_rec] == [(w.event.t_s, w.event.t_boot_s) for w in warn_one]
    assert warn_one, "the drift flight raises no warning: nothing compared"
