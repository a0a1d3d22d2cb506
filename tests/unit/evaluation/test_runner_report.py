import dataclasses
import csv
import json
import numpy as np
import pytest

from skydrift.evaluation.protocol import build_protocol
from skydrift.evaluation.report import summarize, write_report
from skydrift.evaluation.runner import calibrate_context, run_protocol

from .fakes import fake_simulate


@pytest.fixture(scope="module")
def quick_result():
    return run_protocol(build_protocol(quick=True, seed=3), workers=1, progress=False, simulate=fake_simulate)


def test_threshold_comes_from_calibration_runs_only(quick_result):
    p = build_protocol(quick=True, seed=3)
    flights = [fake_simulate(s) for s in p.select(role="calibration")]
    ctx = calibrate_context(flights)
    assert ctx.profile.threshold == pytest.approx(quick_result.context.profile.threshold)
    assert ctx.profile.alpha == 2.5
    assert ctx.baselines["cusum"].tau_ == pytest.approx(quick_result.context.baselines["cusum"].tau_)


def test_parallel_equals_serial(quick_result):
    par = run_protocol(build_protocol(quick=True, seed=3), workers=2, progress=False, simulate=fake_simulate)
    assert [s.run_id for s in par.scores] == [s.run_id for s in quick_result.scores]
    for a, b in zip(par.scores, quick_result.scores):
        for det in a.detectors:
            assert a.detectors[det].warnings_s == b.detectors[det].warnings_s
            np.testing.assert_equal(a.detectors[det].delay_s, b.detectors[det].delay_s)


def test_scores_are_consistent(quick_result):
    for s in quick_result.scores:
        for name, d in s.detectors.items():
            if s.attack is None:
                assert np.isnan(d.delay_s)
            elif d.detected:
                assert d.delay_s >= 0 and d.t_alarm_s >= s.onset_s
                for k, lt in d.lead_time_s.items():
                    if np.isfinite(s.instability_s[k]):
                        assert lt == pytest.approx(s.instability_s[k] - d.t_alarm_s)


def test_summary_json_shape(quick_result):
    summary = summarize(quick_result)
    for name in ("stability_drift", "residual", "tracking", "cusum"):
        d = summary["detectors"][name]
        assert isinstance(d["nominal_runs"], int) and isinstance(d["false_alarm_runs"], int)
        assert d["nominal_runs"] == len([s for s in quick_result.scores if s.attack is None])
        for att in ("imu_bias", "timing_jitter"):
            a = d["attacks"][att]
            for key in ("runs", "detection_rate", "mean_delay_s", "mean_lead_time_s"):
                assert key in a
            assert a["runs"] == len([s for s in quick_result.scores if s.attack == att])
    json.dumps(summary, allow_nan=False)


def test_write_report_files(quick_result, tmp_path):
    write_report(quick_result, tmp_path)
    for f in ("summary.md", "summary.csv", "summary.json", "runs.csv", "fig3_nominal_sd.png", "fig4_imu_bias_sd.png", "fig5_timing_jitter_sd.png"):
        assert (tmp_path / f).stat().st_size > 0, f
    md = (tmp_path / "summary.md").read_text()
    assert "0.016 ± 0.006" in md and "6.8 s" in md and "5.1 s" in md
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert {r["detector"] for r in rows} >= {"stability_drift", "residual", "tracking", "cusum"}
    runs = list(csv.DictReader((tmp_path / "runs.csv").open()))
    assert len(runs) == len(quick_result.scores) + len(quick_result.calibration_scores)
    assert (tmp_path / "fig3_nominal_sd.png").read_bytes()[:4] == b"\x89PNG"


def test_envelope_calibration_variant(tmp_path):
    # build_protocol makes no envelope flights (every regime calibrates); a hand-made protocol may
    q = build_protocol(quick=True, seed=3, regimes=(("hover", "default"), ("slow", "default"), ("square", "default"),
                                                    ("aggressive", "default")), n_nominal=3, n_calibration=1)
    assert not any(r.envelope_calibration for r in q.runs)
    env_run = next(r for r in q.runs if r.scenario == "aggressive" and r.role == "heldout")
    p = dataclasses.replace(q, runs=tuple(dataclasses.replace(r, envelope_calibration=True) if r is env_run else r for r in q.runs))
    res = run_protocol(p, workers=1, progress=False, simulate=fake_simulate)
    env = res.envelope
    assert env is not None
    env_ids = {r.run_id for r in p.runs if r.envelope_calibration}
    # primary: the envelope flight is held out; secondary: it calibrates and is not scored
    assert env_ids <= {s.run_id for s in res.scores}
    assert not env_ids & {s.run_id for s in env.scores}
    assert env_ids <= {s.run_id for s in env.calibration_scores}
    assert env.context.profile.threshold != res.context.profile.threshold
    summary = write_report(res, tmp_path, figures=False)
    assert summary["envelope_calibration"]["protocol"]["calibration_runs"] == len(p.select(role="calibration")) + 1
    assert "Secondary: calibration that includes the envelope flights" in (tmp_path / "summary.md").read_text()


def test_external_executor_gives_the_same_results(quick_result):
    # the path used for a Dask cluster (Client.get_executor()): any concurrent.futures executor
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as ex:
        res = run_protocol(build_protocol(quick=True, seed=3), progress=False, simulate=fake_simulate, executor=ex)
    assert [s.run_id for s in res.scores] == [s.run_id for s in quick_result.scores]
    assert [s.detectors["stability_drift"].warnings_s for s in res.scores] == [
        s.detectors["stability_drift"].warnings_s for s in quick_result.scores
    ]


def test_failed_runs_are_reported_not_fatal():
    from .fakes import flaky_simulate

    res = run_protocol(build_protocol(quick=True, seed=3), workers=1, progress=False, simulate=flaky_simulate)
    ids = {s.run_id for s in res.scores} | {s.run_id for s in res.calibration_scores}
    assert "hover/nominal/00" not in ids and "hover/imu_bias_accel/L2/00" not in ids
    assert len(ids) == len(build_protocol(quick=True)) - 2
    assert sum("failed" in n for n in res.notes) == 2


def test_earlier_than_every_baseline_counts_runs(quick_result):
    from skydrift.evaluation.metrics import warned_first

    summary = summarize(quick_result)
    attacks = [s for s in quick_result.scores if s.attack is not None]
    for det in ("stability_drift", "stability_drift_paper"):
        e = summary["detectors"][det]["earlier_than_every_baseline"]
        won = sum(warned_first(s.detectors[det].t_alarm_s, [s.detectors[b].t_alarm_s for b in e["baselines"]]) for s in attacks)
        assert e["runs"] == len(attacks) and e["earlier_runs"] == won
        assert sum(b["runs"] for b in e["by_attack"].values()) == len(attacks)
    assert set(summary["detectors"]["stability_drift"]["earlier_than_every_baseline"]["baselines"]) <= {"residual", "tracking", "cusum", "ewma"}


def test_the_summary_holds_the_seen_false_warnings_against_what_the_calibration_promised(quick_result):
    """Each held-out run carries its calibration's promised rate (both tests' fitted tails summed);
    the summary turns it into an expected count over the held-out hours and the Poisson chance of
    at least as many warnings as came."""
    from scipy.stats import poisson

    from skydrift.evaluation.runner import promised_false_warnings_per_hour

    ev = quick_result.context.profile.evidence
    rate = ev.alarm.expected_per_hour + ev.limit_alarm.expected_per_hour
    assert promised_false_warnings_per_hour(quick_result.context.profile) == pytest.approx(rate) and rate > 0
    nominal = [s for s in quick_result.scores if s.attack is None and s.role == "heldout"]
    assert all(s.detectors["stability_drift"].promised_per_hour == pytest.approx(rate) for s in nominal)
    hours = sum(s.flight_time_s for s in nominal) / 3600.0
    d = summarize(quick_result)["detectors"]["stability_drift"]
    assert d["promised_false_warnings"] == pytest.approx(rate * hours)
    assert d["promised_false_warnings_per_hour"] == pytest.approx(rate)
    n = d["false_warnings"]
    assert d["chance_of_as_many_if_promised"] == pytest.approx(1.0 if n == 0 else poisson.sf(n - 1, rate * hours))
    # the baselines state no rate, so they carry none
    assert "promised_false_warnings" not in summarize(quick_result)["detectors"]["cusum"]


def test_poisson_at_least():
    from skydrift.evaluation.metrics import poisson_at_least

    assert poisson_at_least(0, 3.0) == 1.0
    assert poisson_at_least(1, 0.01) == pytest.approx(1.0 - np.exp(-0.01))
    assert poisson_at_least(2, 1.0) == pytest.approx(1.0 - 2.0 * np.exp(-1.0))
    assert np.isnan(poisson_at_least(1, float("nan")))


def _fails_or_marks(item):
    import time
    from pathlib import Path

    kind, folder = item
    if kind == "fail":
        raise ValueError("this item fails")
    time.sleep(2.0)
    Path(folder, f"{kind}.done").write_text("")
    return kind


def test_a_failing_item_stops_the_pool_without_running_the_rest(tmp_path):
    """The work not started is dropped and the workers ended (after a Ctrl-C, leaving the pool
    waited for every queued item: 40 s of calibrations)."""
    import time

    from skydrift.evaluation.runner import parallel_map

    items = [("fail", str(tmp_path))] + [(f"slow{k}", str(tmp_path)) for k in range(6)]
    with pytest.raises(ValueError, match="this item fails"):
        parallel_map(_fails_or_marks, items, 2, "test", progress=False)
    time.sleep(3.0)  # what a worker would still do, had it been left running
    assert list(tmp_path.glob("*.done")) == []


def test_the_summary_says_which_rule_decided_and_gives_each_rule_its_own_level(quick_result):
    """Before: the default rule's row carried the paper rule's T, the paper row none, and a
    --rule paper run could not be told from a default one."""
    summary = summarize(quick_result)
    prof = quick_result.context.profile
    d, p = summary["detectors"]["stability_drift"], summary["detectors"]["stability_drift_paper"]
    assert summary["protocol"]["rule"] == "default" == d["rule"]
    assert d["threshold"] == prof.evidence.alarm.h and d["excess_limit"] == prof.evidence.z_limit
    assert p["rule"] == "paper" and p["threshold"] == prof.threshold
