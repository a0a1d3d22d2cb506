"""The CUSUM stage and its alarm level, against closed forms and numpy."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift.sequential import MIN_MARGIN, Cusum, Hold, cusum_batch, excess_peaks, excursion_peaks, fit_alarm_level, held_batch


def test_constant_excess_accumulates_linearly_in_time():
    # z = kappa + 1.5 for 2 s at 50 Hz: S = 1.5 * 2 = 3 sigma*s exactly
    z = np.full(100, 4.0)
    s = cusum_batch(z, np.full(100, 0.02), kappa=2.5, segment=np.zeros(100, dtype=np.int64))
    assert s[-1] == pytest.approx(3.0)
    assert s[49] == pytest.approx(1.5)


def test_excess_below_allowance_never_accumulates_and_clamps_at_zero():
    z = np.r_[np.full(10, 5.0), np.full(50, 0.0)]
    s = cusum_batch(z, np.full(60, 0.1), kappa=2.5, segment=np.zeros(60, dtype=np.int64))
    assert s[9] == pytest.approx(2.5)
    assert s[10] == pytest.approx(2.25)
    assert np.all(s >= 0) and s[-1] == 0.0


def test_new_segment_restarts_and_nan_adds_nothing():
    z = np.array([5.0, 5.0, np.nan, 5.0, 5.0])
    seg = np.array([0, 0, 0, 1, 1])
    s = cusum_batch(z, np.ones(5), kappa=2.5, segment=seg)
    np.testing.assert_allclose(s, [2.5, 5.0, 5.0, 2.5, 5.0])


@given(z=st.lists(st.floats(-5, 15, allow_nan=False) | st.just(float("nan")), min_size=1, max_size=200),
       kappa=st.floats(0.0, 5.0), seed=st.integers(0, 1000))
@settings(max_examples=100, deadline=None)
def test_streaming_equals_batch(z, kappa, seed):
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.01, 0.05, len(z))
    seg = np.cumsum(rng.random(len(z)) < 0.05)
    batch = cusum_batch(np.array(z), dt, kappa, seg)
    c = Cusum(kappa)
    last = None
    for i, (x, d, g) in enumerate(zip(z, dt, seg)):
        if g != last:
            c.reset()
            last = g
        assert c.update(x, d) == pytest.approx(batch[i], abs=1e-12)


def test_excursion_peaks_are_the_maxima_of_each_positive_run():
    s = np.array([0, 1, 3, 2, 0, 0, 5, 0, 0.5])
    np.testing.assert_allclose(excursion_peaks(s), [3, 5, 0.5])
    assert excursion_peaks(np.zeros(5)).size == 0


def test_alarm_level_recovers_exponential_tail():
    # Peaks Exp(beta=2) at 100 per hour: rate(h) = 100 exp(-h/2); for 0.01/h, h = 2 ln(1e4) = 18.42
    rng = np.random.default_rng(3)
    hours = 5.0  # 500 peaks: the largest (~12) stays below the tail's answer, so the tail decides
    peaks = rng.exponential(2.0, int(100 * hours))
    assert MIN_MARGIN * peaks.max() < 2.0 * math.log(1e4)
    lvl = fit_alarm_level(peaks, hours, 0.01, min_h=0.0)
    assert lvl.h == pytest.approx(2.0 * math.log(1e4), rel=0.12)  # a 100-peak tail fixes beta to ~10 %
    assert lvl.expected_per_hour == pytest.approx(0.01, rel=1e-6)
    assert lvl.average_run_length_h == pytest.approx(100.0, rel=1e-6)


def test_alarm_level_never_below_the_largest_nominal_peak_or_the_floor():
    peaks = np.array([0.1, 0.2, 0.3, 0.2, 0.1, 9.0])
    lvl = fit_alarm_level(peaks, 0.01, 1e6, min_h=0.0)  # a huge allowed rate would put h low
    assert lvl.h >= MIN_MARGIN * 9.0
    assert fit_alarm_level(np.array([0.1]), 1.0, 0.01, min_h=7.5).h >= 7.5
    with pytest.raises(ValueError):
        fit_alarm_level(peaks, 1.0, 0.0, min_h=0.0)


@given(z=st.lists(st.floats(-5, 15, allow_nan=False) | st.just(float("nan")) | st.just(float("inf"))
                  | st.just(float("-inf")), min_size=1, max_size=400),
       kappa=st.floats(0.0, 5.0), seed=st.integers(0, 1000), seg_rate=st.sampled_from([0.0, 0.01, 0.2]))
@settings(max_examples=150, deadline=None)
def test_both_batch_paths_reproduce_the_recursion_value_for_value(z, kappa, seed, seg_rate):
    import skydrift.sequential as sequential

    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.01, 0.05, len(z))
    seg = np.cumsum(rng.random(len(z)) < seg_rate)
    # the recursion written out (as ``Cusum.update``, except that inf - inf stays NaN, as the batch always had it)
    stream, s, last = [], 0.0, None
    for x, d, g in zip(z, dt.tolist(), seg.tolist()):
        if g != last:
            s, last = 0.0, g
        inc = (x - kappa) * d
        if inc == inc:
            s = s + inc
            if s < 0.0:
                s = 0.0
        stream.append(s)
    old = sequential.EXCURSION_COST_SAMPLES
    try:
        for cost in (0, 10**9):  # 0: always excursion by excursion (np.cumsum); 10**9: always the loop
            sequential.EXCURSION_COST_SAMPLES = cost
            batch = cusum_batch(np.array(z), dt, kappa, seg)
            np.testing.assert_array_equal(batch, stream)  # exact, NaN where the recursion has NaN
    finally:
        sequential.EXCURSION_COST_SAMPLES = old


def test_hold_fires_only_after_the_condition_has_lasted_the_hold_time():
    t = np.arange(10) * 0.04  # 25 Hz: 0.1 s is reached on the fourth sample of a run (0.12 s)
    cond = np.array([True, True, False, True, True, True, True, False, True, True])
    held = held_batch(t, cond, 0.1)
    # first run lasts 0.04 s: never held; the second starts at 0.12 s, held from 0.24 s (its 4th sample)
    assert held.tolist() == [False, False, False, False, False, False, True, False, False, False]
    # exactly the hold time counts as held
    assert held_batch(np.array([0.0, 0.05, 0.1]), np.ones(3, dtype=bool), 0.1).tolist() == [False, False, True]
    # zero hold: held wherever the condition is
    assert held_batch(t, cond, 0.0).tolist() == cond.tolist()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), min_size=0, max_size=80), st.floats(0.0, 0.3), st.integers(0, 2**31 - 1))
def test_hold_streaming_equals_batch(cond, hold_s, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.06, len(cond)))
    h = Hold(hold_s)
    stream = [h.update(float(ti), bool(c)) for ti, c in zip(t, cond)]
    assert stream == held_batch(t, np.array(cond, dtype=bool), hold_s).tolist()


def test_excess_peaks_are_heights_above_kappa_of_each_run_broken_by_nan_and_segments():
    z = np.array([1.0, 3.0, 4.5, 2.0, 6.0, np.nan, 7.0, 7.5, 8.0, 1.0])
    seg = np.array([0, 0, 0, 0, 0, 0, 0, 0, 1, 1])
    # runs above 2.5: [3.0, 4.5] -> 2.0; [6.0] -> 3.5; NaN breaks; [7.0, 7.5] -> 5.0; new segment: 8.0 -> 5.5
    np.testing.assert_allclose(excess_peaks(z, 2.5, seg), [2.0, 3.5, 5.0, 5.5])
    assert excess_peaks(np.full(5, 1.0), 2.5, np.zeros(5, dtype=np.int64)).size == 0
