"""ULog and DataFlash readers: copied licensed logs, damaged copies, the shared logs when present."""

from __future__ import annotations

import json
import logging
import lzma
import struct
from pathlib import Path

import numpy as np
import pytest

from skydrift.errors import TelemetryError
from skydrift.alignment.airborne import SETTLE_S
from skydrift.alignment.logs import read_log
from skydrift.commands.info import log_info
from skydrift.telemetry.files import detect_kind

DATA = Path(__file__).resolve().parents[2] / "data"
SAMPLE = DATA / "sample_px4_events.ulg.xz"  # PX4 v1.15 SITL, modern topics
OLD = DATA / "esc_status_log.ulg.xz"  # real Pixhawk 1, PX4 v1.9, old topics


@pytest.fixture(scope="module")
def sample_raw() -> bytes:
    return lzma.decompress(SAMPLE.read_bytes())


def test_modern_schema_fields_and_fallbacks():
    d = read_log(SAMPLE)
    assert d.kind == "ulog" and d.autopilot == "px4"
    s = d.samples.validate()
    assert d.stats["thrust_source"].startswith("vehicle_thrust_setpoint")
    assert d.stats["rate_source"] == "vehicle_angular_velocity"
    assert np.isfinite(s.motors).all() and np.isfinite(s.rate_sp_frd_rad_s).all()
    # auto take-off to 2.5 m: the scored part (lift-off settling to touch-down) is mostly above ground
    assert np.median(s.pos_ned_m[:, 2]) < -0.3 and s.pos_ned_m[0, 2] < -0.3
    assert 0.2 < np.median(s.thrust) < 0.8
    assert d.airborne_rule.startswith("landed state")
    assert len(d.estimator_t_s) > 50 and d.estimator_test_ratios.shape[1] == 6
    np.testing.assert_allclose(s.t_s[1:] - s.t_s[:-1], s.t_boot_s[1:] - s.t_boot_s[:-1], atol=1e-6)
    assert s.att_t_boot_s.shape == s.t_boot_s.shape and np.all(s.att_t_boot_s <= s.t_boot_s + 1e-9)


def test_old_schema_uses_older_topics():
    d = read_log(OLD)
    s = d.samples.validate()
    assert d.stats["rate_source"] == "vehicle_attitude"  # rollspeed etc. (no vehicle_angular_velocity in v1.9)
    assert len(s) > 100
    assert np.isfinite(s.motors).all()  # actuator_outputs PWM -> 0..1
    assert 0.0 <= s.motors.min() and s.motors.max() <= 1.0


def test_truncated_ulog_keeps_what_came_before(sample_raw, tmp_path):
    full = read_log(SAMPLE)
    p = tmp_path / "cut.ulg"
    p.write_bytes(sample_raw[: int(len(sample_raw) * 0.93)])
    d = read_log(p)
    assert 0 < len(d.all_samples) < len(full.all_samples)
    n = len(d.all_samples)
    np.testing.assert_array_equal(d.all_samples.pos_ned_m[: n - 1], full.all_samples.pos_ned_m[: n - 1])


def _ulog_messages(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, payload size, type) of each message after the 16-byte file header (no damage assumed)."""
    out, o = [], 16
    while o + 3 <= len(raw):
        size, typ = struct.unpack_from("<HB", raw, o)
        out.append((o, size, typ))
        o += 3 + size
    return out


def test_a_ulog_cut_inside_a_message_says_so(sample_raw, tmp_path):
    """pyulog stops at a cut message without a word (no corruption flag): counted and noted;
    a cut on a message's end cannot be told from a whole log, and says nothing."""
    assert "truncated_tail_bytes" not in read_log(SAMPLE).stats
    o, size, _ = _ulog_messages(sample_raw)[int(len(_ulog_messages(sample_raw)) * 0.9)]
    for cut, tail in ((o + 3 + size // 2, 3 + size // 2), (o + 2, 2), (o, 0)):
        p = tmp_path / "cut.ulg"
        p.write_bytes(sample_raw[:cut])
        d = read_log(p)
        assert d.stats.get("truncated_tail_bytes", 0) == tail, cut
        assert any("the log ends inside its last message" in n for n in d.notes) == bool(tail)


def test_a_truncated_ulg_xz_is_said_in_the_notes(tmp_path):
    xz = SAMPLE.read_bytes()
    p = tmp_path / "cut.ulg.xz"
    p.write_bytes(xz[: len(xz) * 2 // 3])
    d = read_log(p)
    assert d.stats["xz_truncated"] == 1
    notes = log_info(p)["notes"]
    assert any("compressed (.xz) stream is truncated" in n for n in notes)
    assert not any("ends inside its last message" in n for n in notes)  # one cut, said once
    assert not any("compressed" in n for n in read_log(SAMPLE).notes)


def test_a_ulog_whose_definitions_are_lost_to_damage_says_so_in_its_error(sample_raw, tmp_path):
    # one flipped bit in a parameter message's size: pyulog loses the definitions after it,
    # so the required topics are not found; the error says why (before: only what was found)
    o, size, _ = next(m for m in _ulog_messages(sample_raw) if m[2] == ord("P"))
    b = bytearray(sample_raw)
    struct.pack_into("<H", b, o, size ^ (1 << 14))
    p = tmp_path / "param.ulg"
    p.write_bytes(bytes(b))
    with pytest.raises(TelemetryError, match=r"lacks required topics .* \(found: .*\); pyulog reported file corruption.*\(pyulog: File corruption detected"):
        read_log(p)


def test_byte_flipped_ulog_is_read_or_refused_clearly(sample_raw, tmp_path):
    full = read_log(SAMPLE)
    rng = np.random.default_rng(3)
    b = bytearray(sample_raw)
    start = len(b) // 3  # the data section (definitions are at the start)
    for i in rng.integers(start, len(b), 40):
        b[i] ^= 0xFF
    p = tmp_path / "flipped.ulg"
    p.write_bytes(bytes(b))
    d = read_log(p)
    assert len(d.all_samples) > 0.5 * len(full.all_samples)
    d.samples.validate()
    assert "file_corruption" in d.stats


def test_damaged_ulog_header_is_a_clear_error(sample_raw, tmp_path):
    p = tmp_path / "header.ulg"
    p.write_bytes(b"NotAULog" + sample_raw[8:])
    with pytest.raises(TelemetryError):
        read_log(p)


def test_ulog_without_required_topics(tmp_path, sample_raw):
    p = tmp_path / "tiny.ulg"
    p.write_bytes(sample_raw[:3000])  # header and part of the definitions only
    with pytest.raises(TelemetryError):
        read_log(p)


def test_kind_detection_by_content(tmp_path, sample_raw):
    p = tmp_path / "noext"
    p.write_bytes(sample_raw[:64])
    assert detect_kind(p) == "ulog"
    q = tmp_path / "other.dat"
    q.write_bytes(b"hello world, not a log at all")
    with pytest.raises(TelemetryError, match="unknown log type"):
        detect_kind(q)


def test_a_log_is_read_as_what_its_first_bytes_say_whatever_its_name(tmp_path, sample_raw, shared_data):
    """A ULog or DataFlash log renamed .tlog, or without an extension, is read as what it is
    (before: '.tlog' gave 'no usable aligned state samples ... missing LOCAL_POSITION_NED', and a
    DataFlash log without .bin was recognised, then refused: 'must be named .bin')."""
    ulog_as_tlog = tmp_path / "flight.tlog"
    ulog_as_tlog.write_bytes(sample_raw)
    assert detect_kind(ulog_as_tlog) == "ulog"
    bins = _bins(shared_data)
    raw = bins[0].read_bytes()
    for name in ("flight.tlog", "flight", "flight.log"):
        p = tmp_path / name
        p.write_bytes(raw)
        assert detect_kind(p) == "dataflash"
        d = read_log(p)
        assert d.kind == "dataflash" and len(d.all_samples) == len(read_log(bins[0]).all_samples)


def test_all_shared_ulogs_parse(shared_data):
    files = sorted((shared_data / "real").glob("*/*.ulg")) + sorted((shared_data / "px4sitl").glob("*.ulg.xz"))
    if not files:
        pytest.skip("no shared ULogs")
    for f in files:
        d = read_log(f)
        assert len(d.samples) > 30, f
        d.samples.validate()


# -- DataFlash (no licensed DataFlash log can be copied here: shared data only) ---------------
def _bins(shared_data: Path) -> list[Path]:
    files = sorted((shared_data / "real").glob("*/*.BIN")) + sorted((shared_data / "real").glob("*/*.bin"))
    if not files:
        pytest.skip("no shared DataFlash logs")
    return files


def test_all_shared_dataflash_logs_parse_with_airborne_windows(shared_data):
    for f in _bins(shared_data):
        d = read_log(f)
        s = d.samples.validate()
        assert d.kind == "dataflash" and d.autopilot == "ardupilot"
        assert 8.0 < d.sample_rate_hz < 12.0, f  # ~10 Hz logging of XKF1 core 0
        assert np.isfinite(s.motors).all() and np.isfinite(s.rate_sp_frd_rad_s).all()
        assert s.duration_s > 15, f


def test_dataflash_airborne_matches_the_documented_window(shared_data):
    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("good_prop_hover_1.BIN not present")
    s = read_log(p).samples
    # SOURCES.md: airborne (ThO > 0.05) 75.6-143.5 s boot time; NOT_LANDED / LAND_COMPLETE events bracket it
    assert s.t_boot_s[0] == pytest.approx(75.2 + SETTLE_S, abs=0.5)
    assert s.t_boot_s[-1] == pytest.approx(144.7, abs=0.5)  # scored up to the touch-down: nothing trimmed


def test_damaged_dataflash_copies(shared_data, tmp_path):
    p = _bins(shared_data)[0]
    raw = p.read_bytes()
    full = read_log(p)
    cut = tmp_path / "cut.bin"
    cut.write_bytes(raw[: int(len(raw) * 0.7) + 3])
    d = read_log(cut)
    assert 0 < len(d.all_samples) < len(full.all_samples)
    # the cut record is counted and said (DFReader drops it without a word)
    assert 0 < d.stats["truncated_tail_bytes"] < 300
    assert any(f"ends inside its last record ({d.stats['truncated_tail_bytes']} bytes" in n for n in d.notes)
    rng = np.random.default_rng(5)
    b = bytearray(raw)
    for i in rng.integers(len(b) // 10, len(b), 60):
        b[i] ^= 0xFF
    flipped = tmp_path / "flipped.bin"
    flipped.write_bytes(bytes(b))
    d2 = read_log(flipped)
    d2.samples.validate()
    assert len(d2.all_samples) > 0.5 * len(full.all_samples)


def test_ulog_flight_modes_follow_vehicle_status_nav_state():
    # sample_px4_events: PX4 SITL auto take-off, loiter, return (nav_state 17 -> 4 -> 5 -> 4)
    names = [m for _, m in read_log(SAMPLE).flight_modes]
    assert names[:5] == ["LOITER", "TAKEOFF", "LOITER", "RTL", "LOITER"]
    # the Pixhawk 1 log (PX4 v1.9) flies a mission and returns (nav_state 3 -> 5)
    old = read_log(OLD).flight_modes
    assert [m for _, m in old] == ["MISSION", "RTL"]
    times = [t for t, _ in old]
    assert times == sorted(times) and 0.0 < times[0] < times[1]


def test_dataflash_flight_modes_from_the_mode_message(shared_data):
    # SOURCES.md: every prop-damage flight is PosHold (mode 16) for its whole duration
    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    assert [m for _, m in read_log(p).flight_modes] == ["POSHOLD"]


def test_a_record_of_unknown_type_does_not_end_the_dataflash_log(shared_data, tmp_path):
    # DFReader stops indexing at a record whose type has no FMT (one damaged type byte);
    # the reader steps over it and the rest of the log is read
    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    raw = bytearray(p.read_bytes())
    full = read_log(p)
    defined = {raw[o + 3] for o in range(len(raw) - 4) if raw[o:o + 3] == b"\xa3\x95\x80"}
    unknown = next(t for t in range(1, 256) if t not in defined)
    o = raw.index(b"\xa3\x95", len(raw) // 3)
    raw[o + 2] = unknown
    damaged = tmp_path / "unknown_type.bin"
    damaged.write_bytes(bytes(raw))
    d = read_log(damaged)
    assert d.stats["unknown_type_records_blanked"] == 1 and "unread_bytes" not in d.stats
    assert any("unknown type" in n for n in d.notes)
    assert len(d.all_samples) >= len(full.all_samples) - 2  # 294 of 947 before: the rest was lost


def test_pyulogs_damage_messages_never_reach_stdout(sample_raw, tmp_path, capfd, caplog):
    # pyulog prints "File corruption detected ..." to stdout, which is a --json run's only output
    said = []
    for k, frac in enumerate((0.02, 0.05, 0.1, 0.3, 0.6)):
        p = tmp_path / f"cut{k}.ulg"
        p.write_bytes(sample_raw[: int(len(sample_raw) * frac)])
        with caplog.at_level(logging.WARNING, logger="skydrift.telemetry.ulog"):
            try:
                read_log(p)
            except TelemetryError:
                pass
        said += [r.getMessage() for r in caplog.records if "pyulog:" in r.getMessage()]
        caplog.clear()
    assert capfd.readouterr().out == ""
    assert any("corruption" in m.lower() for m in said)  # what it said is logged instead


def test_dataflash_imu_records_with_nan_are_counted_and_noted(shared_data, monkeypatch):
    from skydrift.alignment import ardupilot
    from skydrift.telemetry.dataflash import read_dataflash_records

    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    rec = read_dataflash_records(p)
    rec.streams["IMU"]["GyrX"][::3] = np.nan  # a third of the IMU records damaged
    monkeypatch.setattr(ardupilot, "read_dataflash_records", lambda path: rec)
    d = read_log(p)
    assert d.stats["imu_non_finite"] > 0.2 * len(d.all_samples)
    assert any("IMU record holding NaN" in n for n in d.notes)
    assert np.isnan(d.all_samples.gyro_frd_rad_s[:, 0]).sum() >= d.stats["imu_non_finite"]


def test_a_damaged_format_of_a_type_not_read_does_not_refuse_the_log(shared_data, tmp_path, capfd):
    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    raw = bytearray(p.read_bytes())
    full = read_log(p)
    o = next(o for o in range(len(raw) - 89) if raw[o:o + 3] == b"\xa3\x95\x80" and raw[o + 5:o + 9] == b"GPS\0")
    raw[o + 9] = ord("Y")  # a format character DFReader does not know, in the GPS record's FMT
    damaged = tmp_path / "fmt.bin"
    damaged.write_bytes(bytes(raw))
    d = read_log(damaged)
    assert len(d.all_samples) == len(full.all_samples)
    assert d.stats["formats_neutralised"] == ["GPS"] and any("damaged FMT of GPS" in n for n in d.notes)
    assert capfd.readouterr().out == ""  # DFReader's complaints about the stepped-over records stay off stdout
    # the same damage in a type the detector reads is refused, clearly
    o = next(o for o in range(len(raw) - 89) if raw[o:o + 3] == b"\xa3\x95\x80" and raw[o + 5:o + 9] == b"ATT\0")
    raw[o + 9] = ord("Y")
    damaged.write_bytes(bytes(raw))
    with pytest.raises(TelemetryError, match="Unsupported format char"):
        read_log(damaged)


def test_one_flipped_bit_in_the_format_of_a_type_not_read_is_stepped_over_whatever_dfreader_raises(shared_data, tmp_path):
    # B -> C in the instance field of BARO's FMT: DFReader raises struct.error ("bad char in struct
    # format") while it sizes that field, a message naming no type; the FMT records say which it is
    p = shared_data / "real" / "ardupilot_sitl_motor_fault" / "quad-x_m1.bin"
    if not p.exists():
        pytest.skip("ArduPilot SITL motor-fault log not in the shared data")
    raw = bytearray(p.read_bytes())
    full = read_log(p)

    def flipped(name: bytes) -> Path:
        b = bytearray(raw)
        o = next(o for o in range(len(b) - 89) if b[o:o + 3] == b"\xa3\x95\x80" and b[o + 5:o + 9] == name)
        b[o + 10] ^= 1
        out = tmp_path / f"{name.strip(bytes(1)).decode()}.bin"
        out.write_bytes(bytes(b))
        return out

    for name in (b"BARO", b"GPS\0", b"MAG\0"):
        d = read_log(flipped(name))
        typ = name.strip(bytes(1)).decode()
        assert d.stats["formats_neutralised"] == [typ], name
        assert any(f"damaged FMT of {typ}" in n for n in d.notes)
        assert len(d.all_samples) == len(full.all_samples)
    # the same bit in a type the detector reads: refused, naming it
    with pytest.raises(TelemetryError, match="damaged FMT of ATT"):
        read_log(flipped(b"ATT\0"))


def test_a_long_zeroed_stretch_of_dataflash_is_read_past_not_hung_on(shared_data, tmp_path):
    """400 kB of zeros: the compiled indexer prints one line per byte it steps over, far more than
    a pipe holds while it keeps the GIL; the capture must not block it (before: a hang for good).
    Read in a child process so that a hang fails the test instead of the suite."""
    import subprocess
    import sys

    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "good_prop_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    raw = bytearray(p.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 400_000] = bytes(400_000)
    damaged = tmp_path / "zeroed.bin"
    damaged.write_bytes(bytes(raw))
    code = ("import json, sys; from skydrift.alignment.logs import read_log; d = read_log(sys.argv[1]); "
            "print(json.dumps([d.stats['bad_header_bytes_skipped'], len(d.all_samples), float(d.all_samples.t_boot_s[-1])]))")
    out = subprocess.run([sys.executable, "-c", code, str(damaged)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    skipped, n, last_s = json.loads(out.stdout.strip().splitlines()[-1])
    full = read_log(p)
    assert skipped >= 390_000                                        # counted, not silent
    assert last_s == pytest.approx(float(full.all_samples.t_boot_s[-1]), abs=0.5)  # the data after the hole is kept
    assert 0.5 * len(full.all_samples) < n < len(full.all_samples)


def test_bit_flips_in_the_middle_of_a_dataflash_log_keep_the_records_after_them(shared_data, tmp_path):
    """2000 bit flips in 20 kB at the middle damage, among others, two ATT stamps in a row far ahead:
    the stamps are dropped and said, the second half of the flight is kept (before: 268 of 626
    airborne samples, and the rest of the log silently gone)."""
    import random

    p = shared_data / "real" / "ardupilot_cuav_quad_prop_damage" / "5_mm_cut_hover_1.BIN"
    if not p.exists():
        pytest.skip("prop-damage logs not in the shared data")
    raw = bytearray(p.read_bytes())
    rng, mid = random.Random(1), len(raw) // 2
    for _ in range(2000):
        raw[mid + rng.randrange(20000)] ^= 1 << rng.randrange(8)
    f = tmp_path / "flipped.bin"
    f.write_bytes(bytes(raw))
    d = read_log(f)
    full = read_log(p)
    assert d.stats.get("ATT_dropped_non_increasing", 0) >= 2
    assert any("time stamps dropped" in n and "the records after them are kept" in n for n in d.notes)
    assert d.samples.t_boot_s[-1] == pytest.approx(full.samples.t_boot_s[-1], abs=0.5)
    assert len(d.samples) > 0.9 * len(full.samples)
