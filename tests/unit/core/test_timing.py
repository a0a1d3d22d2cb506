"""The timing group: interval surprise under the nominal interval distribution."""

import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.evidence import fit_group_statistics
from skydrift.synthetic import model_flight, with_imu
from skydrift.timing import MAX_INTERVAL_FACTOR, PRIOR_COUNT, IntervalModel, fit_interval_model


def grid_intervals(n: int, rng: np.random.Generator) -> np.ndarray:
    """Intervals of a scheduler that stamps a 50 Hz stream on a 4 ms grid: 16 / 24 ms alternating, as PX4 lockstep SITL."""
    return np.where(np.arange(n) % 2 == 0, 0.016, 0.024) + 0.0 * rng.random(n)


def test_surprise_is_minus_log_of_the_smoothed_histogram():
    dt = np.array([0.016] * 60 + [0.024] * 30 + [0.020] * 10)
    im = fit_interval_model(dt, 0.02)
    n_bins = int(round(MAX_INTERVAL_FACTOR * 0.02 / 0.001)) + 1
    total = 100 + PRIOR_COUNT * n_bins
    assert len(im.log_prob) == n_bins
    assert im.surprise(0.016) == pytest.approx(-math.log((60 + PRIOR_COUNT) / total))
    assert im.surprise(0.0204) == pytest.approx(-math.log((10 + PRIOR_COUNT) / total))  # binned to 1 ms
    assert im.surprise(0.018) == pytest.approx(-math.log(PRIOR_COUNT / total)) == pytest.approx(im.max_surprise)
    probs = np.exp(im.log_prob)
    assert probs.sum() == pytest.approx(1.0)
    assert im.neutral_surprise == pytest.approx(-(probs * np.log(probs)).sum())


def test_late_lost_and_bad_intervals_are_neutral_not_evidence():
    im = fit_interval_model(np.full(200, 0.02), 0.02)
    for dt in (0.04, 0.2, 0.0, -0.01, float("nan"), float("inf")):
        assert im.surprise(dt) == pytest.approx(im.neutral_surprise)
    batch = im.surprise_batch(np.array([0.02, 0.019, 0.04, np.nan]))
    np.testing.assert_allclose(batch, [im.surprise(x) for x in (0.02, 0.019, 0.04, np.nan)])


def test_interval_model_round_trips_and_needs_data():
    im = fit_interval_model(np.full(50, 0.02), 0.02)
    assert IntervalModel.from_dict(im.to_dict()) == im
    with pytest.raises(ValueError):
        fit_interval_model(np.full(5, 0.02), 0.02)
    with pytest.raises(ValueError):
        fit_interval_model(np.full(50, 0.5), 0.02)  # every interval beyond the scored range


def test_one_odd_interval_moves_the_timing_z_score_by_at_most_one():
    rng = np.random.default_rng(0)
    k = 50
    sets = [grid_intervals(3000, rng) for _ in range(3)]
    im = fit_interval_model(np.concatenate(sets), 0.02)
    res = [np.sqrt(im.surprise_batch(d))[:, None] for d in sets]
    phis = [np.zeros((len(d), 4)) for d in sets]
    valid = [np.ones(len(d), dtype=bool) for d in sets]
    segs = [np.zeros(len(d), dtype=np.int64) for d in sets]
    st = fit_group_statistics("timing", res, phis, valid, segs, k, 2.5, conditioned=False, single_sample_max=im.max_surprise)
    # the same flight with one interval that calibration never saw
    d = grid_intervals(400, rng)
    d[200] = 0.019
    u = np.sqrt(im.surprise_batch(d)) / math.sqrt(st.scales[0].beta[0])
    e = np.convolve(u * u, np.ones(k) / k, mode="valid")
    z = (e - st.mu[0]) / st.sigma[0]
    assert z.max() <= 1.0 + 1e-9
    # without the floor the same single interval is a many-sigma excess (the floor is what holds it)
    st0 = fit_group_statistics("timing", res, phis, valid, segs, k, 2.5, conditioned=False)
    assert ((e - st0.mu[0]) / st0.sigma[0]).max() > 10.0


def _clocked_flight(seed: int, n: int, jitter_from: int | None = None) -> "object":
    """A model flight stamped on a 4 ms scheduler grid (16/24 ms); from ``jitter_from`` on, one interval in
    four is delayed by a random 1-8 ms burst (and the next one shortened), as a CPU hog does to the flight stack."""
    f = with_imu(model_flight(n, seed=seed, noise_scale=0.002), seed=seed)
    rng = np.random.default_rng(seed + 100)
    dt = np.where(np.arange(n) % 2 == 0, 0.016, 0.024)
    if jitter_from is not None:
        for i in range(jitter_from, n - 1, 4):
            b = rng.integers(1, 9) * 0.001
            dt[i] += b
            dt[i + 1] -= b
    t = 100.0 + np.concatenate(([0.0], np.cumsum(dt[1:])))
    return replace(f, t_boot_s=t, t_s=t - 100.0, dt_s=None)


def test_control_loop_jitter_warns_in_the_timing_group_and_nominal_flights_do_not():
    cal = [_clocked_flight(s, 3000) for s in (1, 2, 3)]
    prof = calibrate(cal, vehicle="x500", alpha=2.5)
    assert prof.evidence is not None and prof.evidence.interval_model is not None
    assert "timing" in prof.evidence.group_names
    det = StabilityDriftDetector(prof)
    nominal = det.run(_clocked_flight(7, 3000))
    assert nominal.warnings == []
    attacked = det.run(_clocked_flight(8, 3000, jitter_from=1500))
    assert attacked.warnings, "jitter of one interval in four went unseen"
    onset_t = attacked.t_s[1500]
    first = attacked.warnings[0]
    assert first.t_s > onset_t and first.group == "timing"
