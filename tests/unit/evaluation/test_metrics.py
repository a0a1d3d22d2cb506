import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift.drift import WarningRule
from skydrift.evaluation import metrics as m


def test_first_crossing_plain_and_after_onset():
    t = np.arange(10.0)
    x = np.array([0, 2, 0, 0, 0, 3, 3, 3, 0, 0], dtype=float)
    assert m.first_crossing_time(t, x, 1.0) == 1.0
    assert m.first_crossing_time(t, x, 1.0, after_s=2.0) == 5.0
    assert np.isnan(m.first_crossing_time(t, x, 5.0))


def test_first_crossing_sustained_skips_short_stretches():
    t = np.arange(10.0)
    x = np.array([0, 2, 0, 0, 0, 3, 3, 3, 0, 0], dtype=float)
    assert m.first_crossing_time(t, x, 1.0, sustain_s=2.0) == 5.0
    assert np.isnan(m.first_crossing_time(t, x, 1.0, sustain_s=3.0))


def test_first_crossing_ignores_nan():
    t = np.arange(4.0)
    x = np.array([np.nan, np.nan, 2.0, 0.0])
    assert m.first_crossing_time(t, x, 1.0) == 2.0


def test_alarm_onsets_rising_edges():
    t = np.arange(6.0)
    a = np.array([1, 1, 0, 1, 0, 1], dtype=bool)
    np.testing.assert_array_equal(m.alarm_onsets(t, a), [0.0, 3.0, 5.0])
    assert m.alarm_onsets([], []).size == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 2, allow_nan=False), min_size=1, max_size=300), st.sampled_from([0.0, 0.05, 0.1]), st.sampled_from([0.0, 0.04, 0.2]))
def test_warning_fire_times_match_the_detector_rule(values, min_dur, rearm):
    # The rule applied to the baselines must be the detector's own (drift.WarningRule), sample by sample.
    t = np.arange(len(values)) * 0.02
    x = np.asarray(values)
    rule = WarningRule(1.0, min_duration_s=min_dur, rearm_s=rearm)
    expected = []
    for ti, xi in zip(t, x):
        if rule.update(float(ti), float(xi)) is not None:
            expected.append(ti)
    got = m.warning_fire_times(t, x > 1.0, min_dur, rearm)
    np.testing.assert_allclose(got, expected)


def test_alarm_time_after_onset():
    t = np.arange(10.0)
    above = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1, 0], dtype=bool)
    fires = m.warning_fire_times(t, above, 0.0, 0.0)
    assert m.alarm_time_after(t, above, fires, onset_s=3.0) == 6.0
    # a warning before onset that is still standing at onset counts from the onset on
    above2 = np.array([0, 1, 1, 1, 1, 1, 0, 0, 0, 0], dtype=bool)
    f2 = m.warning_fire_times(t, above2, 0.0, 0.0)
    assert m.alarm_time_after(t, above2, f2, onset_s=3.0) == 3.0
    assert np.isnan(m.alarm_time_after(t, above2, f2, onset_s=7.0))


def test_rolling_std_matches_numpy():
    rng = np.random.default_rng(3)
    t = np.arange(200) * 0.02
    x = rng.normal(size=200)
    out = m.rolling_std(t, x, 0.5)
    for i in (30, 100, 199):
        start = np.searchsorted(t, t[i] - 0.5, side="left")
        assert out[i] == pytest.approx(np.std(x[start : i + 1]), rel=1e-9, abs=1e-12)
    assert np.isnan(out[0])


def test_instability_time_definitions():
    t = np.arange(0, 20, 0.1)
    err = np.where(t > 12, 0.2 + (t - 12), 0.2)
    tilt = np.where(t > 15, 0.3 * np.sin(20 * t), 0.0)
    d_err = m.InstabilityDefinition("e", "tracking_error_m", 0.5)
    d_tilt = m.InstabilityDefinition("o", "tilt_osc_rad", 0.05, sustain_s=0.5, window_s=1.0)
    assert m.instability_time(d_err, t, 5.0, tracking_error_m=err) == pytest.approx(12.4, abs=0.11)
    ti = m.instability_time(d_tilt, t, 5.0, tilt_rad=tilt)
    assert 15.0 < ti < 16.0
    assert np.isnan(m.instability_time(d_tilt, t, 5.0, tracking_error_m=err))
    with pytest.raises(ValueError):
        m.InstabilityDefinition("x", "speed", 1.0)


def test_nan_when_undefined():
    assert np.isnan(m.detection_delay(np.nan, 3.0))
    assert np.isnan(m.lead_time(5.0, np.nan))
    assert m.lead_time(10.0, 4.0) == 6.0
    assert np.isnan(m.false_alarm_rate_per_hour(3, 0.0))
    assert m.false_alarm_rate_per_hour(2, 1800.0) == pytest.approx(4.0)
    assert np.isnan(m.detection_rate([]))
    assert m.detection_rate([True, False, True, True]) == 0.75
    assert np.isnan(m.value_at([0.0, 1.0], [0.0, 1.0], 2.0))
    assert m.value_at([0.0, 1.0], [0.0, 2.0], 0.25) == pytest.approx(0.5)
    s = m.nan_stats([np.nan, 1.0, 3.0])
    assert (s.n, s.mean, s.min, s.max) == (2, 2.0, 1.0, 3.0)
    assert m.nan_stats([]).n == 0 and np.isnan(m.nan_stats([]).mean)


def test_warned_first_strictly_before_every_other():
    from skydrift.evaluation.metrics import warned_first

    nan = float("nan")
    assert warned_first(10.0, [12.0, nan, 10.5])
    assert not warned_first(10.0, [12.0, 9.9])
    assert not warned_first(10.0, [10.0])  # a tie is not a win
    assert warned_first(10.0, [nan, nan]) and warned_first(10.0, [])
    assert not warned_first(nan, [nan])  # no warning never wins
