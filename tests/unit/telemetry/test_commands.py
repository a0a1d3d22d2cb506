"""`skydrift calibrate` and `skydrift analyze` end to end on synthetic tlogs (and the shared SITL set if present)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.profile import VehicleProfile

from . import mavgen

runner = CliRunner()
N = 2000  # 40 s at 50 Hz


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("flights")
    out = {}
    for seed in (1, 2, 3):
        out[f"nominal{seed}"] = mavgen.write_tlog(d / f"nominal{seed}.tlog", mavgen.px4_stream(N, noise=1.0, seed=seed))
    # from 20 s on the reported velocity walks away from the position (0.5 m/s per s)
    out["drift"] = mavgen.write_tlog(d / "drift.tlog", mavgen.px4_stream(N, noise=1.0, seed=4, vel_bias_from_s=20.0))
    return out


@pytest.fixture(scope="module")
def profile_path(flights, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("profile") / "profile.json"
    res = runner.invoke(app, ["calibrate", str(flights["nominal1"]), str(flights["nominal2"]), "-o", str(p), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "threshold T" in res.output
    return p


def test_calibrate_writes_a_loadable_profile(profile_path):
    prof = VehicleProfile.load(profile_path)
    assert prof.sample_rate_hz == pytest.approx(50.0, rel=0.01)
    assert prof.threshold > prof.mu_sd > 0
    assert len(prof.calibration["sources"]) == 2


def test_a_profile_knows_its_autopilot_and_refuses_another_ones_log(flights, profile_path, tmp_path):
    assert VehicleProfile.load(profile_path).autopilot == "px4"
    other = mavgen.write_tlog(tmp_path / "ardupilot.tlog", mavgen.px4_stream(N, noise=1.0, seed=5, autopilot=3))
    res = runner.invoke(app, ["analyze", str(other), "--profile", str(profile_path), "--out", str(tmp_path / "a"),
                              "--no-progress"])
    assert res.exit_code == 2
    assert "calibrated on px4 flights but the stream is from ardupilot" in " ".join(res.output.split())
    # the flights of one profile come from one autopilot
    res = runner.invoke(app, ["calibrate", str(flights["nominal1"]), str(other), "-o", str(tmp_path / "p.json"),
                              "--no-progress"])
    assert res.exit_code == 2 and "different autopilots" in " ".join(res.output.split())
    assert not (tmp_path / "p.json").exists()


def test_calibrate_warns_on_thin_data(flights, tmp_path):
    res = runner.invoke(app, ["calibrate", str(flights["nominal1"]), "-o", str(tmp_path / "p.json"), "--no-progress"])
    assert res.exit_code == 0
    assert "warning" in res.output.lower()


def test_analyze_nominal_runs_and_writes_outputs(flights, profile_path, tmp_path):
    out = tmp_path / "nominal"
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), "--profile", str(profile_path), "--out", str(out),
                              "--html", "--no-progress", "--fail-on-warning"])
    assert res.exit_code == 0, res.output
    for name in ("warnings.jsonl", "drift.csv", "report.png", "report.html", "summary.json"):
        assert (out / name).stat().st_size > 0 or name == "warnings.jsonl"
    assert (out / "warnings.jsonl").read_text() == ""
    with (out / "drift.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert set(rows[0]) >= {"t_s", "t_boot_s", "divergence", "sd", "threshold", "contrib_position", "contrib_rate"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_warnings"] == 0 and summary["kind"] == "tlog"
    assert (out / "report.html").read_text().count("data:image/png;base64,") == 1


def test_analyze_drift_warns_after_onset_and_fail_on_warning(flights, profile_path, tmp_path):
    out = tmp_path / "drift"
    # A drifting velocity *estimate* (position and model unaffected) is an estimator inconsistency: the paper
    # rule's state residual sees it; the default rule reports the velocity group but decides on sensor and
    # rotational evidence (docs/method.md), so this check runs the paper rule.
    res = runner.invoke(app, ["analyze", str(flights["drift"]), "--profile", str(profile_path), "--out", str(out),
                              "--no-progress", "--no-figure", "--rule", "paper"])
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in (out / "warnings.jsonl").read_text().splitlines()]
    assert lines, "a drifting velocity estimate must be warned about"
    assert json.loads((out / "summary.json").read_text())["rule"] == "paper"
    first = lines[0]
    for key in ("t_s", "t_boot_s", "sd", "threshold", "dominant", "t_unix_s"):
        assert key in first
    assert first["sd"] > first["threshold"]
    # onset 20 s after the first cycle; the first message is at t_s = 0
    assert first["t_s"] > 20.0
    assert not (out / "report.png").exists()
    res = runner.invoke(app, ["analyze", str(flights["drift"]), "--profile", str(profile_path), "--out", str(out),
                              "--no-progress", "--no-figure", "--fail-on-warning", "--rule", "paper"])
    assert res.exit_code == 1


def test_analyze_unusable_inputs_exit_2(flights, profile_path, tmp_path):
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(bytes(range(256)) * 50)
    res = runner.invoke(app, ["analyze", str(garbage), "--profile", str(profile_path), "--out", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 2 and "no usable" in res.output
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), "--profile", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "profile" in res.output
    bad_profile = tmp_path / "bad.json"
    bad_profile.write_text("{not json")
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), "--profile", str(bad_profile), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    res = runner.invoke(app, ["calibrate", str(garbage), "-o", str(tmp_path / "p.json"), "--no-progress"])
    assert res.exit_code == 2 and "cannot calibrate" in res.output


def test_analyze_refuses_a_profile_of_another_rate(flights, profile_path, tmp_path):
    prof = VehicleProfile.load(profile_path)
    from dataclasses import replace

    slow = prof.sample_rate_hz / 5
    other = replace(prof, sample_rate_hz=slow, window_s=prof.window_samples / slow).save(tmp_path / "slow.json")
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), "--profile", str(other), "--out", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 2 and "rate" in res.output


def test_px4_sitl_nominal_flights_give_no_warning(shared_data, tmp_path):
    """Calibrate on some nominal PX4 SITL flights (lockstep build), analyze the others: no warning."""
    d = shared_data / "px4sitl"
    cal = [d / f"{n}.tlog" for n in ("hover_nominal_01", "hover_nominal_02", "square_nominal_01", "square_nominal_02",
                                     "slow_line_nominal_01")]
    held_out = [d / f"{n}.tlog" for n in ("hover_nominal_03", "square_nominal_03", "slow_line_nominal_02")]
    if not all(p.exists() for p in cal + held_out):
        pytest.skip("PX4 SITL nominal logs not present")
    p = tmp_path / "sitl.json"
    res = runner.invoke(app, ["calibrate", *map(str, cal), "-o", str(p), "--no-progress"])
    assert res.exit_code == 0, res.output
    for log in held_out:
        out = tmp_path / log.stem
        res = runner.invoke(app, ["analyze", str(log), "--profile", str(p), "--out", str(out), "--no-progress",
                                  "--no-figure", "--fail-on-warning"])
        assert res.exit_code == 0, (log.name, res.output)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["n_warnings"] == 0 and summary["samples_scored"] > 2000


def test_a_flight_in_stretches_shorter_than_the_window_is_not_scored_not_quiet(profile_path, tmp_path):
    # every 40th position cycle onwards 10 are lost: no stretch of the flight fills one SD window
    window = VehicleProfile.load(profile_path).window_samples
    assert window > 40
    items, n_pos = [], 0
    for item in mavgen.px4_stream(N, noise=1.0, seed=5):
        if item[2] == "LOCAL_POSITION_NED":
            n_pos += 1
            if n_pos % 50 >= 40:
                continue
        items.append(item)
    log = mavgen.write_tlog(tmp_path / "stretches.tlog", iter(items))
    res = runner.invoke(app, ["analyze", str(log), "--profile", str(profile_path), "--out", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 2 and "filled the" in res.output
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["scored"] is False and "SD window" in summary["not_scored_reason"]
    assert summary["reader_stats"]["gaps"] > 10


def test_a_log_that_cannot_be_scored_leaves_no_earlier_outputs_and_says_so_in_its_json(flights, profile_path, tmp_path):
    """A reused --out folder: the first run's warnings, drift and figure are gone when the second
    log is not scored (before: they stayed beside a summary saying scored: false); the summary
    gives no warning count (null, not 0) and --json prints it as the one object on stdout."""
    out = tmp_path / "o"
    res = runner.invoke(app, ["analyze", str(flights["drift"]), "--profile", str(profile_path), "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (out / "warnings.jsonl").exists() and (out / "report.png").exists() and (out / "drift.csv").exists()
    window = VehicleProfile.load(profile_path).window_samples
    items, n_pos = [], 0
    for item in mavgen.px4_stream(N, noise=1.0, seed=5):  # stretches shorter than the SD window
        if item[2] == "LOCAL_POSITION_NED":
            n_pos += 1
            if n_pos % (window + 10) >= window - 10:
                continue
        items.append(item)
    log = mavgen.write_tlog(tmp_path / "stretches.tlog", iter(items))
    res = runner.invoke(app, ["analyze", str(log), "--profile", str(profile_path), "--out", str(out), "--no-progress", "--json"])
    assert res.exit_code == 2
    printed = json.loads(res.stdout)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert printed == summary and summary["scored"] is False
    assert summary["n_warnings"] is None and summary["samples_scored"] == 0 and summary["samples_airborne"] > 0
    # a log that cannot be read at all leaves nothing either
    runner.invoke(app, ["analyze", str(flights["drift"]), "--profile", str(profile_path), "--out", str(out), "--no-progress"])
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(bytes(range(100)))
    res = runner.invoke(app, ["analyze", str(garbage), "--profile", str(profile_path), "--out", str(out), "--no-progress"])
    assert res.exit_code == 2 and list(out.iterdir()) == []


def test_a_sweep_with_json_writes_only_json_to_stdout(flights, profile_path, tmp_path):
    # the progress bar of a several-log sweep goes to stderr, never into the JSON on stdout
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), str(flights["drift"]), "--profile", str(profile_path),
                              "--out", str(tmp_path / "o"), "--json", "--progress"])
    assert res.exit_code in (0, 1), res.output
    doc = json.loads(res.stdout)
    assert doc["n_scored"] == 2


def test_an_unusable_output_path_is_refused_before_any_work(flights, profile_path, tmp_path):
    a_file = tmp_path / "afile"
    a_file.write_text("")
    res = runner.invoke(app, ["analyze", str(flights["nominal3"]), "--profile", str(profile_path), "--out", str(a_file)])
    assert res.exit_code == 2 and "exists and is not a directory" in res.output
    res = runner.invoke(app, ["calibrate", str(flights["nominal1"]), "-o", str(tmp_path), "--no-progress"])
    assert res.exit_code == 2 and "is a directory" in res.output


def test_calibrate_says_each_note_once(flights, tmp_path):
    # through the installed entry point: its logging set-up is what printed the notes a second time
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "skydrift", "calibrate", str(flights["nominal1"]), "-o",
                          str(tmp_path / "one.json"), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert (res.stdout + res.stderr).count("only 1 nominal flight(s)") == 1


def test_info_describes_a_log_with_nothing_airborne_and_says_so(tmp_path):
    # the vehicle never leaves the ground: 200 cycles of the synthetic stream's ground phase only
    items = [item for item in mavgen.px4_stream(N, noise=1.0, seed=6)][:600]
    log = mavgen.write_tlog(tmp_path / "ground.tlog", iter(items))
    res = runner.invoke(app, ["info", str(log), "--json"])
    assert res.exit_code == 2
    info = json.loads(res.stdout)
    assert info["samples"] > 10 and info["samples_airborne"] == 0 and "LOCAL_POSITION_NED" in info["streams_hz"]
    assert "no airborne flight found" in info["airborne_error"]


def _stretches_log(path: Path, seed: int = 5) -> Path:
    """A flight whose every 40th position cycle onwards 10 are lost: 40 gaps, one segment each."""
    items, n_pos = [], 0
    for item in mavgen.px4_stream(N, noise=1.0, seed=seed):
        if item[2] == "LOCAL_POSITION_NED":
            n_pos += 1
            if n_pos % 50 >= 40:
                continue
        items.append(item)
    return mavgen.write_tlog(path, iter(items))


def test_the_info_table_says_how_many_stretches_it_leaves_out(tmp_path, monkeypatch):
    log = _stretches_log(tmp_path / "stretches.tlog")
    info = json.loads(runner.invoke(app, ["info", str(log), "--json"]).stdout)
    n = len(info["scored_segments"])
    assert n > 20
    res = runner.invoke(app, ["info", str(log)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert res.output.count("│ scored ") == 11 and f"... {n - 10} more in --json" in res.output
    # the stretches not scored alike (a flight landing and lifting off again and again)
    info["not_scored"] = [{"from": float(k), "to": k + 0.5, "reason": "on the ground"} for k in range(13)]
    monkeypatch.setattr("skydrift.commands.info.log_info", lambda path, profile, sysid=None: info)
    res = runner.invoke(app, ["info", str(log)], env={"COLUMNS": "200"})
    assert res.output.count("│ not scored ") == 11 and "... 3 more in --json" in res.output


def test_a_vehicle_clock_reset_is_said_once_in_the_notes_of_info_and_analyze(profile_path, tmp_path):
    """A reboot in the middle of the log (before: only a logging warning on stderr; the notes said none)."""
    first = list(mavgen.px4_stream(N // 2, noise=1.0, boot_ms0=60_000, seed=7))
    second = list(mavgen.px4_stream(N // 2, noise=1.0, boot_ms0=2_000, seed=8))
    shift = first[-1][0] - second[0][0] + 1.0
    log = mavgen.write_tlog(tmp_path / "reboot.tlog", iter(first + [(t + shift, *rest) for t, *rest in second]))
    info = json.loads(runner.invoke(app, ["info", str(log), "--json"]).stdout)
    said = [n for n in info["notes"] if "clock reset" in n]
    assert said == ["1 vehicle clock reset(s) (the autopilot rebooted?): each starts a new segment (the SD window restarts)"]
    res = runner.invoke(app, ["analyze", str(log), "--profile", str(profile_path), "--out", str(tmp_path / "o"), "--no-progress"])
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["reader_stats"]["clock_resets"] == 1
    assert [n for n in summary["notes"] if "clock reset" in n] == said


def test_gaps_are_said_once_for_every_log_kind():
    """A ULog's gaps (a real Pixhawk's: 6 of them, 7 segments) get the note a tlog's get."""
    info = json.loads(runner.invoke(app, ["info", str(Path(__file__).resolve().parents[2] / "data" / "esc_status_log.ulg.xz"),
                                          "--json"]).stdout)
    assert [n for n in info["notes"] if "gap(s)" in n] == [
        "6 gap(s) in the vehicle's state stream: each starts a new segment (the SD window restarts)"]


@pytest.mark.parametrize("log, wall", [("esc_status_log.ulg.xz", False), ("sample_px4_events.ulg.xz", True)])
def test_the_summary_gives_a_logs_start_on_the_clock_it_is_on(profile_path, tmp_path, log, wall):
    """A ULog's start is on the vehicle's boot clock (a real Pixhawk's: 5076.5 s) unless the logger
    had a wall clock (this SITL log's): t0_boot_s then, never a t0_unix_s that reads as 1970."""
    from skydrift.alignment.logs import read_log

    ulog = Path(__file__).resolve().parents[2] / "data" / log
    out = tmp_path / "u"
    runner.invoke(app, ["analyze", str(ulog), "--profile", str(profile_path), "--out", str(out), "--no-progress", "--no-figure"])
    s = json.loads((out / "summary.json").read_text())
    t0 = read_log(ulog).t0_unix_s
    assert s["kind"] == "ulog"
    assert (s["t0_unix_s"], s["t0_boot_s"]) == ((t0, None) if wall else (None, t0))


def test_the_skip_counts_are_shown_by_name_in_both_consoles():
    from skydrift.commands.output import skipped_text

    assert skipped_text({"stale_state": 31, "gaps": 1, "samples": 900, "bad_data": 0}) == "gaps=1, stale_state=31"
    assert skipped_text({"samples": 10}) == ""


def test_calibrate_refuses_a_flight_given_twice_an_attack_run_and_options_it_cannot_honour(flights, tmp_path):
    """A flight given twice (its path again, or a copy) was scored by its own copy when each flight
    is held out in turn: alarm levels far too low, false warnings after.  A log whose run sidecar
    labels it an attack was calibrated as nominal.  --with-group under the paper rule was ignored.
    An --out under a file failed only after reading and fitting.  Each is now exit 2 at once."""
    import shutil

    a, b = flights["nominal1"], flights["nominal2"]
    out = tmp_path / "p.json"
    copy = shutil.copy(a, tmp_path / "copy.tlog")
    for logs, match in (([a, a], "same flight"), ([a, copy], "same flight")):
        r = runner.invoke(app, ["calibrate", *map(str, logs), "-o", str(out), "--no-progress"])
        assert r.exit_code == 2 and match in r.output, r.output
    attacked = Path(shutil.copy(b, tmp_path / "hover_imu_bias_acc_x_09.tlog"))
    attacked.with_suffix(".json").write_text(json.dumps({"scenario": "hover", "attack": "imu_bias_drift"}))
    r = runner.invoke(app, ["calibrate", str(a), str(attacked), "-o", str(out), "--no-progress"])
    assert r.exit_code == 2 and "labels it an attack run (imu_bias_drift)" in r.output, r.output
    nominal = Path(shutil.copy(b, tmp_path / "hover_nominal_09.tlog"))
    nominal.with_suffix(".json").write_text(json.dumps({"scenario": "hover", "attack": "none"}))
    r = runner.invoke(app, ["calibrate", str(a), str(nominal), "-o", str(out), "--no-progress", "--rule", "paper",
                            "--with-group", "motor_balance"])
    assert r.exit_code == 2 and "paper rule has no groups" in r.output, r.output
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = runner.invoke(app, ["calibrate", str(a), str(nominal), "-o", str(blocker / "p.json"), "--no-progress"])
    assert r.exit_code == 2 and "is a file, not a folder" in r.output and "nominal flights" not in r.output, r.output
    assert not out.exists()
    r = runner.invoke(app, ["calibrate", str(a), str(nominal), "-o", str(out), "--no-progress"])  # a nominal sidecar: fine
    assert r.exit_code == 0 and out.exists(), r.output


def test_a_tlog_of_two_vehicles_says_so_and_sysid_reads_either(flights, profile_path, tmp_path):
    """A recording of two vehicles (the monitor's --record with --all-vehicles) was read for the
    first autopilot heard only, with nothing but a count of messages left out, and no way to read
    the other: the note now names the other system and --sysid reads it, as it reads alone."""
    nominal = list(mavgen.px4_stream(N, noise=1.0, seed=1, sysid=1))
    drift = list(mavgen.px4_stream(N, noise=1.0, seed=4, vel_bias_from_s=20.0, sysid=2))
    both = mavgen.write_tlog(tmp_path / "both.tlog", sorted(nominal + drift, key=lambda x: x[0]))
    alone = mavgen.write_tlog(tmp_path / "alone.tlog", drift)
    res = runner.invoke(app, ["analyze", str(both), "-p", str(profile_path), "-o", str(tmp_path / "first"), "--no-figure",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    notes = json.loads((tmp_path / "first" / "summary.json").read_text())["notes"]
    assert any("system 1 read (the first heard)" in n and "(2) left out: --sysid N" in n for n in notes), notes
    for log, out, extra in ((both, "second", ["--sysid", "2"]), (alone, "alone", [])):
        res = runner.invoke(app, ["analyze", str(log), "-p", str(profile_path), "-o", str(tmp_path / out), "--no-figure",
                                  "--no-progress", "--rule", "paper", *extra])  # the rule this synthetic drift trips
        assert res.exit_code == 0, res.output
    second, ref = ([json.loads(x)["t_boot_s"] for x in (tmp_path / d / "warnings.jsonl").read_text().splitlines()]
                   for d in ("second", "alone"))
    assert ref and second == ref
    info = runner.invoke(app, ["info", str(both), "--sysid", "2", "--json"])
    assert info.exit_code == 0 and "system 2 read (as asked)" in info.output, info.output
    absent = runner.invoke(app, ["info", str(both), "--sysid", "7"])
    assert absent.exit_code == 2 and "no autopilot of system 7 on this log (autopilots heard: 1, 2)" in absent.output
    cal = runner.invoke(app, ["calibrate", str(both), str(flights["nominal2"]), "-o", str(tmp_path / "p.json"), "--no-progress"])
    assert cal.exit_code == 0 and "--sysid N reads one of them" in cal.output, cal.output
