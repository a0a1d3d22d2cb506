import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.errors import TelemetryError
from skydrift.evaluation.logs import INSTABILITY_NAMES, PRIMARY, find_runs, read_run, split_roles

SHARED = Path(os.environ.get("SKYDRIFT_SHARED", Path(__file__).resolve().parents[3] / ".." / "shared"))
PX4 = SHARED / "data" / "px4sitl"
needs_data = pytest.mark.skipif(not (PX4 / "README.md").exists(), reason="shared PX4 SITL data not available")


def test_folder_without_runs_is_a_clear_error(tmp_path):
    (tmp_path / "junk.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"hello": 1}))
    (tmp_path / "orphan.json").write_text(json.dumps({"scenario": "hover", "attack": "none"}))  # no log next to it
    with pytest.raises(TelemetryError):
        find_runs(tmp_path)
    with pytest.raises(FileNotFoundError):
        find_runs(tmp_path / "missing")


def test_cli_exit_2_on_unusable_logs_folder(tmp_path):
    r = CliRunner().invoke(app, ["evaluate", "--logs", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    r = CliRunner().invoke(app, ["evaluate", "--logs", str(tmp_path), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    # an alpha the profiles cannot hold is refused before anything runs (it once failed after the simulations)
    for a in ("0", "-1"):
        r = CliRunner().invoke(app, ["evaluate", "--quick", "--alpha", a, "--out", str(tmp_path / "o")])
        assert r.exit_code == 2 and "--alpha must be a finite number > 0" in r.output and not (tmp_path / "o").exists()


@needs_data
def test_roles_split_by_board_and_scenario():
    runs = find_runs(PX4)
    roles = split_roles(runs)
    by = {r.name: r for r in runs}
    assert all(roles[n] == "attack" for n, r in by.items() if r.attack is not None)
    # leave-one-flight-out: every nominal flight is scored held out (calibrated on the others)
    assert all(roles[n] == "heldout" for n, r in by.items() if r.attack is None)
    assert by["hover_timing_jitter_01"].board == "nolockstep"
    assert by["hover_timing_jitter_lockstep_01"].board == "default"
    assert by["hover_imu_bias_gyro_x_01"].variant == "gyro"


@needs_data
def test_read_run_maps_sidecar_times_to_the_tlog_clock():
    run = {r.name: r for r in find_runs(PX4)}["hover_imu_bias_acc_x_01"]
    f = read_run(run)
    side = run.sidecar
    assert f.onset_s == pytest.approx(side["times"]["t_on"]["tlog_rel_s"], abs=0.01)
    assert set(f.instability_s) == set(INSTABILITY_NAMES)
    # 2 m first crossed 29.05 s after t_on on the PX4 clock; PX4 clock is ~1.3 % slower than wall clock here
    assert f.instability_s["gt_2m"] - f.onset_s == pytest.approx(29.05, rel=0.02)
    assert f.instability_s[PRIMARY] == f.instability_s["gt_2m"]  # hover: the 2 m crossing
    assert np.isnan(f.instability_s["gt_3m"])  # never crossed
    # ground truth around the crossing is indeed about 2 m
    i = np.searchsorted(f.truth_t_s, f.instability_s["gt_2m"])
    assert f.tracking_error_m[i] == pytest.approx(2.0, abs=0.15)
    assert f.estimator_test_ratios.shape[0] == f.estimator_t_s.shape[0] > 0


@needs_data
def test_evaluate_a_small_log_folder(tmp_path):
    from skydrift.evaluation.logs import evaluate_logs
    from skydrift.evaluation.report import write_report

    names = ["hover_nominal_01", "hover_nominal_02", "hover_nominal_03", "hover_imu_bias_acc_x_01"]
    for n in names:
        for f in PX4.glob(f"{n}.*"):
            if not f.name.endswith(".ulg.xz"):
                (tmp_path / f.name).symlink_to(f)
    (tmp_path / "broken.json").write_text("{")  # skipped with a warning, the rest is still scored
    res = evaluate_logs(tmp_path, progress=False, workers=1)
    assert res.calibration_scores == []
    by = {s.run_id: s for s in res.scores}
    assert set(by) == set(names)
    # leave-one-flight-out: a nominal flight never calibrates its own score; the attack run never calibrates
    nominal = names[:3]
    for n in nominal:
        assert sorted(by[n].meta["calibrated_on"]) == sorted(set(nominal) - {n})
    assert sorted(by["hover_imu_bias_acc_x_01"].meta["calibrated_on"]) == sorted(nominal)
    out = tmp_path / "out"
    summary = write_report(res, out, figures=False)
    for name in ("stability_drift", "stability_drift_paper", "residual", "tracking", "cusum"):
        d = summary["detectors"][name]
        assert d["nominal_runs"] == 3 and d["attacks"]["imu_bias"]["runs"] == 1
    run = next(r for r in summary["runs"] if r["run_id"] == "hover_imu_bias_acc_x_01")
    sd = run["detectors"]["stability_drift"]
    assert run["magnitude_unit"] == "m/s^2"
    if sd["delay_s"] is not None:  # the bias at the warning is the ramp's: 0.15 m/s^2 per s since onset
        assert sd["magnitude_at_warning"] == pytest.approx(0.15 * sd["delay_s"], rel=1e-6)
        assert sd["lead_time_first_2m_s"] == pytest.approx(by["hover_imu_bias_acc_x_01"].instability_s["gt_2m"] - sd["t_alarm_s"])
    md = (out / "summary.md").read_text()
    assert "## Every attack run" in md and "hover_imu_bias_acc_x_01" in md
    import csv

    rows = {r["run_id"]: r for r in csv.DictReader((out / "runs.csv").open())}
    assert rows["hover_imu_bias_acc_x_01"]["magnitude_unit"] == "m/s^2"  # the unit of its magnitude columns


@needs_data
def test_calibrate_from_another_folder_never_uses_a_scored_flight(tmp_path):
    from skydrift.evaluation.logs import evaluate_logs

    cal, score = tmp_path / "cal", tmp_path / "score"
    cal.mkdir()
    score.mkdir()
    for folder, names in ((cal, ["hover_nominal_01", "hover_nominal_02", "hover_imu_bias_gyro_x_01"]),
                          (score, ["hover_nominal_03", "hover_imu_bias_acc_x_01"])):
        for n in names:
            for f in PX4.glob(f"{n}.*"):
                if not f.name.endswith(".ulg.xz"):
                    (folder / f.name).symlink_to(f)
    res = evaluate_logs(score, progress=False, workers=1, calibrate_from=cal)
    for s in res.scores:  # the attack run in the calibration folder is never a calibration flight
        assert sorted(s.meta["calibrated_on"]) == ["hover_nominal_01", "hover_nominal_02"]
    assert {s.run_id for s in res.scores} == {"hover_nominal_03", "hover_imu_bias_acc_x_01"}


def test_cli_dask_without_the_extra_is_a_clear_error(tmp_path, monkeypatch):
    pytest.importorskip("skydrift.sim")
    # the 'test' extra installs dask: make it unimportable for this test (a None entry in sys.modules)
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    r = CliRunner().invoke(app, ["evaluate", "--quick", "--dask", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "skydrift[dask]" in r.output


SIDECAR = {"scenario": "hover", "attack": "imu_bias_drift", "px4": {"board": "px4_sitl_default"},
           "times": {"t_on": {"unix_s": 1.0e9, "tlog_rel_s": 10.0}},
           "attack_params": {"param": "CAL_ACC0_XOFF", "rate_per_s": 0.15},
           "ground_truth_summary": {"thresholds": {"2.0": {"since_t_on": {"first_rel_t_on_s": 3.0}}}}}


@pytest.mark.parametrize("path, value, field", [
    (("attack",), ["imu_bias_drift"], "attack"),
    (("px4",), "px4_sitl_default", "px4"),
    (("times",), [1, 2], "times"),
    (("times", "t_on", "unix_s"), [1.0], "times.t_on.unix_s"),
    (("attack_params",), [1], "attack_params"),
    (("attack_params", "rate_per_s"), "fast", "attack_params.rate_per_s"),
    (("ground_truth_summary", "thresholds", "2.0"), "x", "ground_truth_summary.thresholds.2.0"),
])
def test_a_sidecar_field_of_the_wrong_type_skips_that_run_and_names_the_field(tmp_path, path, value, field):
    import copy

    bad = copy.deepcopy(SIDECAR)
    node = bad
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    for name, meta in (("good", SIDECAR), ("bad", bad)):
        (tmp_path / f"{name}.json").write_text(json.dumps(meta))
        (tmp_path / f"{name}.tlog").write_bytes(b"")  # find_runs only looks for the log
    skipped: list[str] = []
    runs = find_runs(tmp_path, skipped)
    assert [r.name for r in runs] == ["good"]
    assert runs[0].sidecar["attack_params"]["rate_per_s"] == 0.15 and runs[0].attack == "imu_bias"
    assert len(skipped) == 1 and skipped[0].startswith("skipped bad.json: invalid sidecar, field " + field)


def test_unreadable_ground_truth_scores_the_run_without_it(tmp_path):
    import gzip
    import shutil

    shutil.copy(Path(__file__).resolve().parents[2] / "data" / "hover_nominal_01_first26s.tlog.xz",
                tmp_path / "run.tlog.xz")
    (tmp_path / "run.json").write_text(json.dumps({**SIDECAR, "attack": "none"}))
    (tmp_path / "run.gt.csv.gz").write_bytes(gzip.compress(b""))  # an empty extract
    f = read_run(find_runs(tmp_path)[0])
    assert len(f.telemetry) > 100  # the telemetry is scored ...
    assert f.truth_t_s.size == 0 and np.isnan(f.observed_error_m).all()  # ... without truth, and says so
    assert "ground truth unreadable" in f.meta["truth_note"] and "not a ground-truth extract" in f.meta["truth_note"]
    (tmp_path / "run.gt.csv.gz").write_bytes(b"not gzip at all")
    assert "ground truth unreadable" in read_run(find_runs(tmp_path)[0]).meta["truth_note"]
