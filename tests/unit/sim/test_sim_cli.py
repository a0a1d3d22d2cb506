"""``skydrift simulate``: files written, options reach the attack, bad options exit 2."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.commands.simulate import build_attacks


def _run(*args):
    return CliRunner().invoke(app, ["simulate", *args, "--no-progress"])


def test_simulate_writes_tlog_truth_and_meta(tmp_path):
    out = tmp_path / "run"
    r = _run("--scenario", "hover", "--attack", "imu-bias", "--sensor", "gyro", "--axis", "y", "--gyro-rate", "0.01",
             "--onset", "1", "--duration", "3", "--altitude", "5", "--yaw-deg", "90", "--seed", "4", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert (out / "flight.tlog").stat().st_size > 0 and (out / "truth.csv.gz").exists()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 4 and meta["onset_s"] == 1.0 and meta["mission"]["altitude_m"] == 5.0
    assert meta["mission"]["yaw_rad"] == pytest.approx(1.5707963, rel=1e-6)
    a = meta["attack"][0]
    assert a["kind"] == "imu_bias" and a["gyro_rate_rad_s2"] == [0.0, 0.01, 0.0] and a["accel_rate_m_s3"] == [0.0, 0.0, 0.0]
    assert "error > 0.5 m" in r.output


@pytest.mark.parametrize("args", [
    ("--scenario", "loop"),
    ("--attack", "gps-spoof"),
    ("--attack", "imu-bias", "--axis", "w"),
    ("--attack", "jitter", "--jitter-delay-min", "9", "--jitter-delay-max", "1"),
    ("--udp", "127.0.0.1:14550"),
    ("--speed", "-2"),
    ("--duration", "-5"),
])
def test_bad_options_exit_2_with_a_message(args, tmp_path):
    r = _run(*args, "--out", str(tmp_path / "x"))
    assert r.exit_code == 2
    assert "error" in r.output.lower()
    assert not (tmp_path / "x" / "flight.tlog").exists()


def test_a_parameter_without_an_attack_says_to_choose_one(tmp_path):
    r = _run("--param", "foo=1", "--out", str(tmp_path / "x"))
    assert r.exit_code == 2 and "choose an attack with --attack" in " ".join(r.output.split())
    r = _run("--attack", "imu-bias", "--param", "foo=1", "--out", str(tmp_path / "x"))
    assert r.exit_code == 2 and "none of the attacks imu-bias has this parameter" in " ".join(r.output.split())


def test_build_attacks_combines():
    atk = build_attacks("imu-bias,jitter", 5.0, "both", "z", 0.1, 0.002, 2.0, 0.1, 0.01, 0.5, 1.0, 5.0, 0.0, 30.0)
    assert [a.kind for a in atk] == ["imu_bias", "timing_jitter"]
    assert atk[0].accel_rate_m_s3 == (0.0, 0.0, 0.1) and atk[0].gyro_rate_rad_s2 == (0.0, 0.0, 0.002)
    assert atk[1].delay_ms == (1.0, 5.0) and atk[1].onset_s == 5.0
    assert build_attacks("none", 5.0, "accel", "x", 0.1, 0.0, None, 0.1, 0.0, 0.5, 1.0, 2.0, 0.0, 3.0) == []


def test_unwritable_output_directory_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = _run("--scenario", "hover", "--duration", "1", "--out", str(blocker / "sub"))
    assert r.exit_code == 2 and "cannot create" in r.output


def test_wind_and_jitter_distribution_options_reach_the_config(tmp_path):
    out = tmp_path / "w"
    r = _run("--scenario", "hover", "--duration", "2", "--wind-n", "3", "--gust", "1.5", "--attack", "jitter",
             "--onset", "0.5", "--jitter-dist", "exponential", "--out", str(out))
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["wind"]["mean_ned_m_s"] == [3.0, 0.0, 0.0] and meta["config"]["wind"]["gust_m_s"] == 1.5
    assert meta["attack"][0]["distribution"] == "exponential"
    assert _run("--turbulence", "-1", "--out", str(tmp_path / "z")).exit_code == 2
    assert _run("--attack", "jitter", "--jitter-dist", "pareto", "--out", str(tmp_path / "z")).exit_code == 2
