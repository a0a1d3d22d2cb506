"""End to end: the built-in simulator streams an IMU-bias attack over UDP on 127.0.0.1, the live
monitor warns, and `skydrift analyze` on the monitor's recording gives the same warnings (same
t_s clock: seconds since the first message received).

The stream is sped up 6x (every time that decides a warning is on the vehicle clock, so the
speed changes nothing; tests/unit/monitor/test_mon_pipeline.py checks 1x..50x without UDP); 6x
keeps the whole test near 20 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from skydrift.cli import app

pytestmark = pytest.mark.slow

SPEED = 6.0


def _cli(*args: str) -> None:
    r = CliRunner().invoke(app, list(args))
    assert r.exit_code == 0, r.output


def _skydrift(*args: str) -> list[str]:
    return [sys.executable, "-c", "from skydrift.cli import main; main()", *args]


def _jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_simulated_attack_streamed_live_warns_like_analyze_on_the_recording(tmp_path, free_udp_port):
    for seed in (1, 2):
        _cli("simulate", "--scenario", "hover", "--seed", str(seed), "--out", str(tmp_path / f"nom{seed}"), "--no-progress")
    profile = tmp_path / "profile.json"
    _cli("calibrate", str(tmp_path / "nom1" / "flight.tlog"), str(tmp_path / "nom2" / "flight.tlog"), "-o", str(profile), "--no-progress")

    port = free_udp_port()
    rec, live = tmp_path / "rec.tlog", tmp_path / "live.jsonl"
    monitor = subprocess.Popen(
        _skydrift("monitor", f"udpin:127.0.0.1:{port}", "--profile", str(profile), "--record", str(rec),
                  "--jsonl", str(live), "--exit-on-idle", "2", "--no-live", "--heartbeat-timeout", "60",
                  "--stats-json", str(tmp_path / "stats.json")),
        stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 30
        for line in monitor.stderr:  # wait until it listens
            if "waiting for a vehicle HEARTBEAT" in line or time.monotonic() > deadline:
                break
        sim = subprocess.run(
            _skydrift("simulate", "--scenario", "hover", "--attack", "imu-bias", "--onset", "5", "--accel-rate", "0.3",
                      "--seed", "5", "--udp", f"udpout:127.0.0.1:{port}", "--speed", str(SPEED),
                      "--out", str(tmp_path / "attack"), "--no-progress"),
            capture_output=True, text=True, timeout=120,
        )
        assert sim.returncode == 0, sim.stderr
        err = monitor.stderr.read()
        assert monitor.wait(timeout=30) == 0, err
    finally:
        if monitor.poll() is None:
            monitor.kill()

    live_w = _jsonl(live)
    assert live_w, f"the monitor raised no warning:\n{err}"
    # the test that fired beyond its level (the CUSUM beyond h, or the excess beyond its limit)
    assert all(w["sysid"] == 1 and (w["statistic"] > w["limit"] if w["trigger"] == "cusum" else w["excess"] > w["excess_limit"])
               for w in live_w)

    _cli("analyze", str(rec), "--profile", str(profile), "--out", str(tmp_path / "an"), "--no-progress", "--no-figure")
    ref = _jsonl(tmp_path / "an" / "warnings.jsonl")
    assert ref, "analyze on the recording found no warning"
    # the same warnings, nothing more, nothing less: replay scores up to the end of the data as live does
    assert [w["t_s"] for w in live_w] == pytest.approx([r["t_s"] for r in ref], abs=1e-9)
    assert [w["t_boot_s"] for w in live_w] == pytest.approx([r["t_boot_s"] for r in ref], abs=1e-9)
    for w, r in zip(live_w, ref):
        assert w["sd"] == pytest.approx(r["sd"], rel=1e-9)
        assert w["threshold"] == pytest.approx(r["threshold"], rel=1e-12)
    stats = json.loads((tmp_path / "stats.json").read_text())
    # the recording is the whole incoming link
    assert stats["link"]["recorded"] == stats["link"]["messages"] + stats["link"]["not_decoded"]
