"""``evaluate --dask``: the protocol run, and the recorded-log evaluation (``--logs``), on a Dask
cluster (``distributed.LocalCluster``) through ``dask_executor`` give the serial run's results,
file for file (summary.json, runs.csv)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from skydrift.evaluation.logs import evaluate_logs
from skydrift.evaluation.protocol import build_protocol
from skydrift.evaluation.report import write_report
from skydrift.evaluation.runner import dask_executor, run_protocol

from .fakes import fake_simulate

PX4 = Path(os.environ.get("SKYDRIFT_SHARED", Path(__file__).resolve().parents[3] / ".." / "shared")) / "data" / "px4sitl"


@pytest.fixture
def dask_cluster():
    if os.environ.get("CI", "").lower() != "true":
        pytest.importorskip("distributed", reason="the dask extra is not installed")
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_protocol_on_dask_equals_the_serial_run(dask_cluster, tmp_path):
    serial = run_protocol(build_protocol(quick=True, seed=3), workers=1, progress=False, simulate=fake_simulate)
    ex = dask_executor(dask_cluster)
    try:
        on_dask = run_protocol(build_protocol(quick=True, seed=3), workers=1, progress=False, simulate=fake_simulate,
                               executor=ex)
    finally:
        ex.shutdown(wait=True)
    a = write_report(serial, tmp_path / "serial", figures=False)
    b = write_report(on_dask, tmp_path / "dask", figures=False)
    assert a["detectors"] == b["detectors"]
    assert (tmp_path / "serial" / "runs.csv").read_text() == (tmp_path / "dask" / "runs.csv").read_text()
    sa, sb = (json.loads((tmp_path / x / "summary.json").read_text()) for x in ("serial", "dask"))
    for s in (sa, sb):
        s.pop("elapsed_s", None)
    assert sa["detectors"] == sb["detectors"] and sa["protocol"] == sb["protocol"]


@pytest.mark.skipif(not (PX4 / "README.md").exists(), reason="shared PX4 SITL data not available")
def test_log_evaluation_on_dask_equals_the_serial_run(dask_cluster, tmp_path):
    """``evaluate --logs DIR --dask``: reading and leave-one-out calibrations on the cluster."""
    folder = tmp_path / "logs"
    folder.mkdir()
    for n in ("hover_nominal_01", "hover_nominal_02", "hover_nominal_03", "hover_imu_bias_acc_x_01"):
        for f in PX4.glob(f"{n}.*"):
            if not f.name.endswith(".ulg.xz"):
                (folder / f.name).symlink_to(f)
    serial = evaluate_logs(folder, progress=False, workers=1)
    ex = dask_executor(dask_cluster)
    submitted = []
    submit = ex.submit
    ex.submit = lambda fn, *a, **kw: submitted.append(fn) or submit(fn, *a, **kw)  # count what the cluster ran
    try:
        on_dask = evaluate_logs(folder, progress=False, workers=1, executor=ex)
    finally:
        ex.shutdown(wait=True)
    assert len(submitted) >= 4 + 4  # every log read and every calibration (3 left-out + 1 full) went to the cluster
    assert len(serial.scores) == len(on_dask.scores) == 4
    write_report(serial, tmp_path / "serial", figures=False)
    write_report(on_dask, tmp_path / "dask", figures=False)
    assert (tmp_path / "serial" / "runs.csv").read_text() == (tmp_path / "dask" / "runs.csv").read_text()
    sa, sb = (json.loads((tmp_path / x / "summary.json").read_text()) for x in ("serial", "dask"))
    for s in (sa, sb):
        s.pop("elapsed_s", None)
    assert sa == sb
