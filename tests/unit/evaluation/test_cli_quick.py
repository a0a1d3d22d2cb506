"""``skydrift evaluate --quick`` end to end on the built-in simulator (a few short runs)."""

import json

from typer.testing import CliRunner

from skydrift.cli import app


def test_quick_evaluation_writes_the_report(tmp_path):
    out = tmp_path / "ev"
    r = CliRunner().invoke(app, ["evaluate", "--quick", "--out", str(out), "--no-progress", "--workers", "2"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"]["quick"] is True
    assert summary["calibration"]["alpha"] == 2.5
    dets = summary["detectors"]
    assert set(dets) >= {"stability_drift", "residual", "tracking", "cusum"}
    for d in dets.values():
        assert d["nominal_runs"] == summary["protocol"]["heldout_nominal_runs"]
        assert 0 <= d["false_alarm_runs"] <= d["nominal_runs"]
        for att in ("imu_bias", "timing_jitter"):
            a = d["attacks"][att]
            assert a["runs"] >= 1
            assert a["detection_rate"] is None or 0.0 <= a["detection_rate"] <= 1.0
    for f in ("summary.md", "summary.csv", "fig3_nominal_sd.png", "fig4_imu_bias_sd.png", "fig5_timing_jitter_sd.png"):
        assert (out / f).exists()
    # reproducible by seed: a second run gives the same numbers
    out2 = tmp_path / "ev2"
    r2 = CliRunner().invoke(app, ["evaluate", "--quick", "--out", str(out2), "--no-progress", "--no-figures", "--workers", "1"])
    assert r2.exit_code == 0, r2.output
    s2 = json.loads((out2 / "summary.json").read_text())
    assert s2["detectors"] == summary["detectors"]
