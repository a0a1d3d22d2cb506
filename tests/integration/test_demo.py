"""The embedded default job: `skydrift demo` runs end to end on the built-in simulator."""

import json
import math

from typer.testing import CliRunner

from skydrift.alignment.logs import read_log
from skydrift.cli import app
from skydrift.profile import VehicleProfile

from figure_spy import saved_figure  # tests/ is on sys.path (tests/conftest.py)


def test_demo_warns_before_visible_instability(tmp_path):
    res = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--calibration-flights", "2", "--seed", "3"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["attack"] == "imu-bias"
    # the warning comes after the onset, and before the ground truth shows the degradation
    assert summary["warning_t_s"] > summary["onset_s"]
    assert math.isfinite(summary["instability_t_s"])
    assert summary["lead_time_s"] == summary["instability_t_s"] - summary["warning_t_s"]
    assert summary["lead_time_s"] > 0
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    lines = (tmp_path / "warnings.jsonl").read_text().splitlines()
    assert any(json.loads(line)["t_s"] == summary["warning_t_s"] for line in lines)
    # drift.csv numbers the segments as the warnings do (it said 1 where warnings.jsonl said 0)
    import csv

    rows = {round(float(r["t_s"]), 6): r["segment"] for r in csv.DictReader((tmp_path / "drift.csv").open())}
    for line in lines:
        w = json.loads(line)
        assert rows[round(w["t_s"], 6)] == str(w["segment"])
    assert "lead time" in res.output
    # the profile knows its (simulated PX4) autopilot, and the demo's own flight log reads as one
    prof = VehicleProfile.load(tmp_path / "profile.json")
    assert prof.autopilot == read_log(tmp_path / "flight" / "flight.tlog").autopilot == "px4"


def test_demo_rejects_unknown_attack(tmp_path):
    res = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--attack", "laser"])
    assert res.exit_code == 2
    assert "laser" in res.output and "gyro-bias" in res.output  # the refusal lists the registry's names


def test_demo_default_calibration_gives_no_warning_on_a_nominal_flight(tmp_path):
    """The demo's default calibration (flights, their duration) is not so short that a nominal flight warns."""
    res = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--attack", "none", "--no-plot"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["attack"] == "none" and summary["onset_s"] is None
    assert summary["warning_t_s"] is None
    assert (tmp_path / "warnings.jsonl").read_text() == ""


def test_demo_plot_and_console_describe_the_rule_that_fired(tmp_path, monkeypatch):
    """The default rule warns (CUSUM against h, or the excess against its limit): demo.png draws those tests
    against their levels, its warning line says what fired it, and the console gives h and the limit."""
    saved = saved_figure(monkeypatch)
    res = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--calibration-flights", "2", "--seed", "3"],
                             env={"COLUMNS": "200"})  # one table row a line
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    first = [json.loads(line) for line in (tmp_path / "warnings.jsonl").read_text().splitlines()
             if json.loads(line)["t_s"] == summary["warning_t_s"]][0]
    assert first["rule"] == "default"
    h, limit = first["limit"], first["excess_limit"]
    labels = {ax.get_ylabel(): ax.get_legend_handles_labels()[1] for ax in saved["fig"].axes}
    assert f"h = {h:.3g} σ·s" in labels["$S_t$ (σ·s)"]
    assert f"limit = {limit:.3g} σ" in labels["$Z_t$ (σ)"]
    assert not any("threshold T" in x for v in labels.values() for x in v)
    assert all(f"early warning: {first['decision']}" in v for v in labels.values())
    out = " ".join(res.output.split())
    assert f"CUSUM level h = {h:.3g} σ·s, limit on the excess {limit:.3g} σ" in out
    assert f"({first['decision']}, dominant: {first['group']})" in out
    assert summary["warning_decision"] == first["decision"]
