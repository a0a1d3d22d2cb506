"""The adaptive-attacker study of ``skydrift evaluate``: the threshold-aware attacker on the built-in simulator."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from skydrift.evaluation import adaptive
from skydrift.evaluation.protocol import build_protocol
from skydrift.evaluation.report import write_report
from skydrift.evaluation.runner import DETECTORS, EvaluationResult, calibrate_context, score_flight, simulate_run


def test_hidden_error_is_the_largest_error_between_onset_and_warning():
    t = np.arange(10.0)
    err = np.array([5.0, 0.1, 0.2, 0.9, 0.3, 0.4, 2.0, 3.0, np.nan, 1.0])
    assert adaptive.hidden_error(t, err, 1.0, 6.0) == 0.9  # t = 6 (the warning) and before onset excluded
    assert adaptive.hidden_error(t, err, 1.0, 7.5) == 3.0
    assert adaptive.hidden_error(t, err, 1.0, float("nan")) == 3.0  # never warned: the whole flight after onset
    assert adaptive.hidden_error(t, err, 8.0, 9.0) == 1.0  # only a NaN in the interval: the warning sample's error
    assert adaptive.hidden_error(t, err, 5.5, 6.0) == 2.0  # warned at the first sample after onset: its error
    assert math.isnan(adaptive.hidden_error(t, err, 7.5, 8.0))  # nothing finite from onset to the warning


@pytest.fixture(scope="module")
def tiny():
    """A calibration on the quick protocol's square calibration flights (2 x 30 s); its adaptive runs fly the square."""
    p = build_protocol(quick=True, seed=5)
    flights = [simulate_run(s) for s in p.select(role="calibration", scenario="square")]
    ctx = calibrate_context(flights)
    calib_scores = [score_flight(f, ctx, s) for f, s in zip(flights, p.select(role="calibration", scenario="square"))]
    return p, ctx, calib_scores


def test_study_scores_every_detector_and_lands_in_summary(tiny, tmp_path):
    p, ctx, calib_scores = tiny
    specs = adaptive.protocol_specs(p)
    assert [(s.scenario, s.aware_of) for s in specs] == [("square", "default"), ("square", "paper")]
    result = EvaluationResult(protocol=p, context=ctx, scores=calib_scores, calibration_scores=[], elapsed_s=0.0)
    scores = adaptive.run_study(result, p, workers=1, progress=False)
    assert result.adaptive is scores and len(scores) == 2
    for s in scores:
        assert set(s.hidden_error_m) == set(DETECTORS)
        assert s.attacker["final_bias"] >= 0 and s.attacker["n_warnings"] >= 0  # the attacker's own account
        for d in DETECTORS:
            if s.warned[d]:
                assert s.t_alarm_s[d] >= s.onset_s
            else:
                assert math.isnan(s.t_alarm_s[d])
                assert s.hidden_error_m[d] == pytest.approx(s.max_tracking_error_m)
            assert s.hidden_error_m[d] <= s.max_tracking_error_m
    summary = write_report(result, tmp_path)
    ad = json.loads((tmp_path / "summary.json").read_text())["adaptive_attacker"]
    assert ad == json.loads(json.dumps(summary["adaptive_attacker"]))
    for rule, s in zip(("default", "paper"), scores):
        cell = ad["table"]["square"][rule]
        for d in DETECTORS:
            assert cell[d]["runs"] == 1 and cell[d]["warned_runs"] == int(s.warned[d])
            assert cell[d]["max_hidden_error_m"] == pytest.approx(s.hidden_error_m[d])
    assert (tmp_path / "adaptive_hidden_error.png").read_bytes()[:4] == b"\x89PNG"
    assert "Adaptive attacker" in (tmp_path / "summary.md").read_text()


def test_a_higher_threshold_hides_more_damage(tiny):
    """The attacker aware of the paper rule pushes further against a higher threshold: T doubled (through alpha)."""
    _, ctx, _ = tiny
    spec = next(s for s in adaptive.protocol_specs(build_protocol(quick=True, seed=5)) if s.aware_of == "paper")
    low = adaptive.run_adaptive(ctx, spec)
    prof = ctx.profile
    high_ctx = dataclasses.replace(ctx, profile=prof.with_alpha((2.0 * prof.threshold - prof.mu_sd) / prof.sigma_sd))
    assert high_ctx.profile.threshold == pytest.approx(2.0 * prof.threshold)
    high = adaptive.run_adaptive(high_ctx, spec)
    det = adaptive.ATTACKER_TARGET["paper"]
    assert high.attacker["final_bias"] > low.attacker["final_bias"]
    assert high.hidden_error_m[det] > low.hidden_error_m[det]
