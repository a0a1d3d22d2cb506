"""tlog reading: synthetic tlogs written in tmp_path, damaged copies, the copied excerpt, shared logs."""

from __future__ import annotations

import lzma
import struct
from pathlib import Path

import numpy as np
import pytest

from skydrift.alignment import MavlinkAligner
from skydrift.errors import TelemetryError
from skydrift.samples import SampleArrays
from skydrift.alignment.airborne import SETTLE_S
from skydrift.alignment.logs import read_log

from . import mavgen

DATA = Path(__file__).resolve().parents[2] / "data"
N = 1500  # 30 s


@pytest.fixture(scope="module")
def tlog(tmp_path_factory) -> Path:
    return mavgen.write_tlog(tmp_path_factory.mktemp("tlog") / "synthetic.tlog", mavgen.px4_stream(N, noise=1.0))


def test_synthetic_tlog_reads_airborne_part_only(tlog):
    d = read_log(tlog)
    assert d.kind == "tlog" and d.autopilot == "px4"
    raw = tlog.read_bytes()
    assert d.t0_unix_s == pytest.approx(struct.unpack(">Q", raw[:8])[0] * 1e-6)
    a, s = d.all_samples, d.samples
    assert len(a) == N
    # landed state (1 Hz) says in the air from 2 s to 29 s of the flight; minus the lift-off settling,
    # nothing trimmed before the touch-down (a fault that ends a flight is scored)
    flight_t = a.t_boot_s - a.t_boot_s[0]
    assert s.t_boot_s[0] - a.t_boot_s[0] == pytest.approx(2.0 + SETTLE_S, abs=0.05)
    assert s.t_boot_s[-1] - a.t_boot_s[0] == pytest.approx(29.0, abs=0.05)
    assert d.airborne.sum() == len(s)
    assert len(np.unique(s.segment)) == 1
    assert flight_t[-1] == pytest.approx(0.02 * (N - 1), abs=1e-6)
    assert len(d.estimator_t_s) == N // 5 and d.estimator_test_ratios.shape == (N // 5, 6)
    assert d.stats["bad_data"] == 0 and d.stats["truncated_tail_bytes"] == 0


def test_replay_equals_live_alignment(tlog):
    """read_log gives exactly what the streaming aligner gives on the same messages."""
    d = read_log(tlog)
    al = MavlinkAligner(t0_s=d.t0_unix_s)
    live = []
    for t, m in mavgen.messages(mavgen.px4_stream(N, noise=1.0)):
        t = round(t * 1e6) * 1e-6  # the tlog stores µs
        live += al.update(m, t)
    live = SampleArrays.from_samples(live)
    for name in ("t_boot_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "motors", "segment"):
        np.testing.assert_allclose(getattr(d.all_samples, name), getattr(live, name), atol=1e-9, err_msg=name)
    np.testing.assert_allclose(d.all_samples.t_s, live.t_s, atol=2e-6)


def test_truncated_tlog_keeps_what_came_before(tlog, tmp_path):
    raw = tlog.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(raw[: int(len(raw) * 0.6) + 5])  # ends inside a packet
    d = read_log(cut)
    full = read_log(tlog)
    assert 0 < d.stats["truncated_tail_bytes"] < 300
    assert 0.5 * len(full.all_samples) < len(d.all_samples) < 0.65 * len(full.all_samples)
    n = len(d.all_samples)
    np.testing.assert_array_equal(d.all_samples.pos_ned_m, full.all_samples.pos_ned_m[:n])


def test_byte_flipped_tlog_resynchronises_and_counts(tlog, tmp_path):
    rng = np.random.default_rng(7)
    b = bytearray(tlog.read_bytes())
    for i in rng.integers(100, len(b), 60):
        b[i] ^= 0xFF
    bad = tmp_path / "flipped.tlog"
    bad.write_bytes(bytes(b))
    d = read_log(bad)
    full = read_log(tlog)
    assert d.stats["bad_data"] > 0 and d.stats["bad_data"] == d.stats["packets_undecodable"]
    assert any("damaged" in n for n in d.notes)
    assert len(d.all_samples) > 0.9 * len(full.all_samples)
    d.samples.validate()


def test_xz_tlog_and_truncated_xz(tlog, tmp_path):
    raw = tlog.read_bytes()
    xz = tmp_path / "synthetic.tlog.xz"
    xz.write_bytes(lzma.compress(raw))
    d = read_log(xz)
    assert len(d.all_samples) == N
    trunc = tmp_path / "trunc.tlog.xz"
    trunc.write_bytes(xz.read_bytes()[: len(xz.read_bytes()) * 2 // 3])
    d2 = read_log(trunc)
    assert d2.stats.get("xz_truncated") == 1
    assert 0 < len(d2.all_samples) < N
    # said, not only counted (before: a warning on stderr only)
    assert any("compressed (.xz) stream is truncated" in n for n in d2.notes)
    assert not any("compressed" in n for n in d.notes)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "empty"),
        (b"\x00" * 5, "too short|no usable|empty"),
        (bytes(range(256)) * 40, "no usable"),
    ],
)
def test_unusable_tlogs_raise_clear_errors(tmp_path, content, match):
    p = tmp_path / "bad.tlog"
    p.write_bytes(content)
    with pytest.raises(TelemetryError, match=match):
        read_log(p)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(TelemetryError, match="no such file"):
        read_log(tmp_path / "nope.tlog")
    with pytest.raises(TelemetryError, match="directory"):
        read_log(tmp_path)


def test_tlog_without_state_streams_names_them(tmp_path):
    hb = [x for x in mavgen.px4_stream(200) if x[2] in ("HEARTBEAT", "SERVO_OUTPUT_RAW")]
    p = mavgen.write_tlog(tmp_path / "hb.tlog", hb)
    with pytest.raises(TelemetryError, match="LOCAL_POSITION_NED"):
        read_log(p)


def test_never_airborne_is_a_clear_error(tmp_path):
    ground = mavgen.write_tlog(tmp_path / "ground.tlog", mavgen.px4_stream(400, ground_s=100.0))
    with pytest.raises(TelemetryError, match="no airborne"):
        read_log(ground)


def test_copied_px4_sitl_excerpt():
    d = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    assert d.kind == "tlog" and d.autopilot == "px4"
    assert d.airborne_rule.startswith("landed state")
    s = d.samples.validate()
    assert 400 < len(s) < 1300
    # climbing to / hovering at 10 m
    assert -11.0 < s.pos_ned_m[:, 2].min() and s.pos_ned_m[:, 2].max() < -1.0
    assert 40 < d.sample_rate_hz < 70
    assert d.stats["bad_data"] == 0


def test_all_shared_tlogs_parse(shared_data):
    files = sorted((shared_data / "px4sitl").glob("*.tlog")) + sorted((shared_data / "real").glob("*/*.tlog"))
    if not files:
        pytest.skip("no shared tlogs")
    for f in files:
        d = read_log(f)
        assert len(d.samples) > 50, f
        d.samples.validate()
        if f.parent.name == "px4sitl":
            assert d.autopilot == "px4" and d.sample_rate_hz > 35, f
            assert len(d.estimator_t_s) > 100, f
        else:
            assert d.autopilot == "ardupilot", f


def test_simulator_tlog_reads_back_as_its_direct_telemetry(tmp_path):
    """The built-in simulator sends PX4's messages; its tlog must give exactly its own telemetry."""
    sim = pytest.importorskip("skydrift.sim")
    flight = sim.simulate("square", seed=3, duration_s=15.0)
    paths = flight.write(tmp_path)
    d = read_log(paths["tlog"])
    tel, got = flight.telemetry, d.all_samples
    assert len(got) == len(tel)
    for name in ("t_s", "t_boot_s", "dt_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "motors",
                 "rate_sp_frd_rad_s", "segment"):
        np.testing.assert_array_equal(getattr(got, name), getattr(tel, name), err_msg=name)
    np.testing.assert_array_equal(got.rotation_dt_s()[1:], tel.rotation_dt_s()[1:])
    np.testing.assert_allclose(d.estimator_test_ratios, flight.estimator_test_ratios, atol=1e-6)
    assert d.stats["stale_control"] == 0 and d.stats["stale_state"] == 0


def test_tlog_flight_modes_are_read_from_the_vehicles_heartbeats_and_reach_the_report_timeline():
    """The PX4 SITL excerpt in tests/data (first 26 s of hover_nominal_01): the vehicle switches
    from LOITER to OFFBOARD 2 s after its first heartbeat (pymavlink's names of PX4's custom modes)."""
    from skydrift.calibration import calibrate
    from skydrift.detector import StabilityDriftDetector
    from skydrift.report.timeline import build_timeline

    ld = read_log(Path(__file__).resolve().parents[2] / "data" / "hover_nominal_01_first26s.tlog.xz")
    names = [m for _, m in ld.flight_modes]
    assert names[:2] == ["LOITER", "OFFBOARD"], ld.flight_modes
    times = [t for t, _ in ld.flight_modes]
    assert times == sorted(times) and 0.0 <= times[0] < times[1] <= ld.all_samples.t_s[-1]
    assert all(a != b for a, b in zip(names, names[1:]))  # one entry per change, not per heartbeat
    result = StabilityDriftDetector(calibrate([ld.samples], rule="paper"), rule="paper").run(ld.samples)
    tl = build_timeline(ld, result)
    assert [s.label for s in tl.modes][:2] == ["LOITER", "OFFBOARD"]
    assert tl.modes[0].t_end_s == pytest.approx(times[1])


def _records(raw: bytes) -> list[int]:
    """Offsets of a tlog's records (8-byte stamp + MAVLink packet), assuming no damage."""
    out, o = [], 0
    while o + 11 <= len(raw) and raw[o + 8] in (0xFE, 0xFD):
        out.append(o)
        n = raw[o + 9] + (8 if raw[o + 8] == 0xFE else 12) + (13 if raw[o + 8] == 0xFD and raw[o + 10] & 1 else 0)
        o += 8 + n
    return out


@pytest.fixture(scope="module")
def excerpt() -> bytes:
    return lzma.decompress((DATA / "hover_nominal_01_first26s.tlog.xz").read_bytes())


def test_a_damaged_first_stamp_does_not_shift_the_rest(excerpt, tmp_path):
    clean = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    p = tmp_path / "first_zero.tlog"
    p.write_bytes(bytes(8) + excerpt[8:])  # the first packet's arrival time zeroed
    damaged = read_log(p)
    # the start is the next stamp that agrees with the others: every time within one packet interval
    assert damaged.t0_unix_s == pytest.approx(clean.t0_unix_s, abs=0.05)
    np.testing.assert_allclose(damaged.samples.t_s, clean.samples.t_s, atol=0.05)
    assert len(damaged.samples) == len(clean.samples)


@pytest.mark.parametrize("damage", ["zeros", "noise"])
def test_damage_before_the_first_intact_packet_keeps_the_arrival_clock(excerpt, tmp_path, damage):
    """The first record (stamp and packet) zeroed or overwritten: the start is the first packet
    that begins a chain, so the arrival clock is kept (before: a start time of 0, every later
    stamp 'damaged' and replaced, the times thrown away for the vehicle clock)."""
    clean = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    first = _records(excerpt)[1]  # the first record's length
    head = bytes(first) if damage == "zeros" else np.random.default_rng(5).integers(0, 256, first, dtype=np.uint8).tobytes()
    p = tmp_path / f"{damage}_first.tlog"
    p.write_bytes(head + excerpt[first:])
    d = read_log(p)
    assert d.t0_unix_s == pytest.approx(clean.t0_unix_s, abs=0.05)
    assert "bad_timestamps" not in d.stats and not any("do not advance" in n for n in d.notes)
    np.testing.assert_allclose(d.samples.t_s, clean.samples.t_s, atol=0.05)
    assert d.stats["leading_damaged_bytes"] == first
    assert any(f"{first} of them at the start, before the first intact packet" in n for n in d.notes)


def test_stamps_that_do_not_advance_leave_the_vehicle_clock(excerpt, tmp_path):
    raw = bytearray(excerpt)
    offsets = _records(excerpt)
    assert len(offsets) > 1000
    for o in offsets:
        struct.pack_into(">Q", raw, o, 1_700_000_000_000_000)  # every packet stamped alike
    p = tmp_path / "constant.tlog"
    p.write_bytes(bytes(raw))
    d = read_log(p)
    assert any("do not advance" in n for n in d.notes)
    s = d.samples
    np.testing.assert_allclose(np.diff(s.t_s), np.diff(s.t_boot_s), atol=1e-9)  # the vehicle clock's intervals
    assert s.t_s[-1] - s.t_s[0] > 5.0


def test_injected_packets_on_another_clock_lose_nothing_and_are_noted(excerpt, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    clean = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    mav = None
    out, n_pos, n_fake = bytearray(), 0, 0
    offsets = _records(excerpt) + [len(excerpt)]
    for a, b in zip(offsets[:-1], offsets[1:]):
        out += excerpt[a:b]
        if excerpt[a + 8] == 0xFD and int.from_bytes(excerpt[a + 15:a + 18], "little") == 32:  # LOCAL_POSITION_NED
            n_pos += 1
            if mav is None:
                mav = mavlink.MAVLink(None, srcSystem=excerpt[a + 13], srcComponent=excerpt[a + 14])
            if n_pos % 50 == 0:  # once a second, a CRC-valid position with time_boot_ms = 0
                out += excerpt[a:a + 8] + mav.local_position_ned_encode(0, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0).pack(mav)
                n_fake += 1
    assert n_fake >= 10
    p = tmp_path / "injected.tlog"
    p.write_bytes(bytes(out))
    d = read_log(p)
    assert d.stats["clock_resets"] == 0 and d.stats["clock_outliers"] == n_fake
    assert any("another vehicle clock" in n for n in d.notes)
    assert len(d.samples) == len(clean.samples) and len(np.unique(d.samples.segment)) == len(np.unique(clean.samples.segment))


def test_a_log_cut_inside_the_first_packet_of_its_type_keeps_everything_before(excerpt, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    clean = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    packet = mavlink.MAVLink(None, srcSystem=1).debug_vect_encode(b"cut", 0, 1.0, 2.0, 3.0).pack(mavlink.MAVLink(None))
    p = tmp_path / "cut.tlog"
    p.write_bytes(excerpt + excerpt[:8] + packet[:12])  # a type the log has not had yet, cut short by the end
    d = read_log(p)
    assert len(d.samples) == len(clean.samples)
    assert d.stats["truncated_tail_bytes"] == 20 and any("truncated tail" in n for n in d.notes)


def test_a_tlog_without_heartbeats_says_its_vehicle_is_unknown(tmp_path):
    stream = [item for item in mavgen.px4_stream(600, noise=1.0) if item[2] != "HEARTBEAT"]
    d = read_log(mavgen.write_tlog(tmp_path / "no_heartbeat.tlog", iter(stream)))
    assert d.autopilot == "unknown" and any("no HEARTBEAT" in n for n in d.notes)
    assert not any("no HEARTBEAT" in n for n in read_log(mavgen.write_tlog(tmp_path / "with.tlog", mavgen.px4_stream(600))).notes)


def test_a_zeroed_stretch_is_counted_and_said_and_packets_of_unknown_types_are_not_damage(excerpt, tmp_path):
    """50 kB of zeros in the middle: the bytes stepped over are counted and the hole in the state
    stream is a counted gap, both said in the notes (before: 'gaps 0', no note, only
    stale_state). The clean excerpt's packets of ids the dialect does not know (PX4's events)
    are stepped over by the indexer too: counted apart, never as damage."""
    clean = read_log(DATA / "hover_nominal_01_first26s.tlog.xz")
    assert clean.stats["skipped_bytes"] == 0 and clean.stats["packets_of_unknown_types"] > 0
    assert not any("skipped (damage)" in n for n in clean.notes)
    raw = bytearray(excerpt)
    mid = len(raw) // 2
    raw[mid:mid + 50_000] = bytes(50_000)
    p = tmp_path / "zeroed.tlog"
    p.write_bytes(bytes(raw))
    d = read_log(p)
    # the zeros and the parts of the two packets they cut into
    assert 50_000 <= d.stats["skipped_bytes"] < 50_000 + 2 * 300
    assert d.stats["gaps"] >= 1 and d.stats["segments"] >= 2
    assert any(f"{d.stats['skipped_bytes']} bytes between packets skipped" in n for n in d.notes)
    assert any("gap(s) in the vehicle's state stream" in n for n in d.notes)
    assert d.all_samples.t_boot_s[-1] == pytest.approx(clean.all_samples.t_boot_s[-1], abs=0.1)  # read on after it


def test_a_frame_kept_alive_after_the_byte_walk_does_not_fail_the_log(tlog):
    """A sampling profiler (a Dask worker's, with threads) holds the frames it sees; one that held the
    frame of the walk over the bytes between packets kept its view of the file mapping alive, and
    closing the reader failed the whole log (``BufferError: cannot close exported pointers exist``,
    an intermittent sweep failure).  Here a profile hook keeps every such frame."""
    import sys

    from skydrift.telemetry import tlog as tlog_module

    kept = []

    def hold(frame, event, arg):
        if event == "return" and frame.f_code is tlog_module._unindexed_bytes.__code__:
            kept.append(frame)

    sys.setprofile(hold)
    try:
        d = read_log(tlog)
    finally:
        sys.setprofile(None)
    assert kept and len(d.samples) > 0
