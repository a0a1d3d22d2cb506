"""``skydrift analyze LOG... --out DIR``: a sweep over many logs gives the same files serially, over a
process pool and on a Dask cluster (``distributed.LocalCluster``); one LOG keeps its layout.
(``evaluate --dask``: tests/unit/evaluation/test_dask_executor.py.)
"""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from skydrift.cli import app

pytestmark = pytest.mark.slow


def _cli(*args: str, code: int = 0):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == code, r.output
    return r


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    for seed in (1, 2):
        _cli("simulate", "--scenario", "hover", "--seed", seed, "--out", d / f"nom{seed}", "--no-progress")
    _cli("simulate", "--scenario", "hover", "--attack", "imu-bias", "--onset", "5", "--accel-rate", "0.3", "--seed", "5",
         "--out", d / "attack", "--no-progress")
    _cli("calibrate", d / "nom1" / "flight.tlog", d / "nom2" / "flight.tlog", "-o", d / "profile.json", "--no-progress")
    bad = d / "broken.tlog"
    bad.write_bytes(b"not a log at all" * 10)
    logs = [d / "nom1" / "flight.tlog", d / "attack" / "flight.tlog", bad, d / "nom2" / "flight.tlog"]
    return d, logs


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def dask_cluster():
    if os.environ.get("CI", "").lower() != "true":
        pytest.importorskip("distributed", reason="the dask extra is not installed")
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_sweep_serial_pool_and_dask_write_identical_outputs(flights, dask_cluster, tmp_path):
    d, logs = flights
    prof = d / "profile.json"
    # one unusable log: every other log is still analyzed, the index says which failed, exit 2
    _cli("analyze", *logs, "--profile", prof, "--out", tmp_path / "serial", "--no-figure", "--no-progress", code=2)
    _cli("analyze", *logs, "--profile", prof, "--out", tmp_path / "pool", "--no-figure", "--no-progress", "--jobs", "2", code=2)
    _cli("analyze", *logs, "--profile", prof, "--out", tmp_path / "dask", "--no-figure", "--no-progress", "--dask", dask_cluster, code=2)
    serial = _files(tmp_path / "serial")
    index = json.loads(serial["index.json"])
    assert [e["out"] for e in index["logs"]] == ["flight.tlog", "flight.tlog-2", "broken.tlog", "flight.tlog-3"]
    assert [e["status"] for e in index["logs"]] == ["ok", "ok", "error", "ok"]
    assert index["logs"][1]["n_warnings"] >= 1 and index["n_warned"] >= 1
    assert {"flight.tlog-2/warnings.jsonl", "flight.tlog-2/drift.csv", "flight.tlog-2/summary.json"} <= set(serial)
    assert _files(tmp_path / "pool") == serial
    assert _files(tmp_path / "dask") == serial

    # one LOG: today's layout, the same files as its directory in the sweep
    _cli("analyze", logs[1], "--profile", prof, "--out", tmp_path / "one", "--no-figure", "--no-progress")
    one = _files(tmp_path / "one")
    assert set(one) == {"warnings.jsonl", "drift.csv", "summary.json"}
    assert {k: v for k, v in serial.items() if k.startswith("flight.tlog-2/")} == {f"flight.tlog-2/{k}": v for k, v in one.items()}
