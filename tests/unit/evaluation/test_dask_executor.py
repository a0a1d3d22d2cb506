"""``evaluate --dask``: the protocol run on a Dask cluster (``distributed.LocalCluster``) through
``dask_executor`` gives the serial run's results, file for file (summary.json, runs.csv)."""

from __future__ import annotations

import json
import os

import pytest

from skydrift.evaluation.protocol import build_protocol
from skydrift.evaluation.report import write_report
from skydrift.evaluation.runner import dask_executor, run_protocol

from .fakes import fake_simulate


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
