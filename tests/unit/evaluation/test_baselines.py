import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import lfilter

from skydrift.errors import NotCalibratedError
from skydrift.evaluation.baselines import CusumDetector, EwmaDetector, InnovationRatioDetector, TrackingErrorDetector


def _nominal(seed, n=3, length=500):
    rng = np.random.default_rng(seed)
    return [1.0 + 0.1 * rng.normal(size=length) for _ in range(n)]


def test_unfitted_detectors_raise():
    for det in (CusumDetector(), EwmaDetector(), TrackingErrorDetector()):
        with pytest.raises(NotCalibratedError):
            det.update(1.0, 0.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 5, allow_nan=False), min_size=1, max_size=200), st.floats(0, 2), st.floats(0.1, 5))
def test_cusum_streaming_matches_recursion(values, b, tau):
    det = CusumDetector(b=b, tau=tau)
    s = 0.0
    for i, v in enumerate(values):
        det.update(v, float(i))
        s = max(0.0, s + v - b)
        assert det.statistic == pytest.approx(s)
        assert det.alarm == (s > tau)


def test_cusum_fit_from_nominal_only_and_detects_a_shift():
    nom = _nominal(1)
    det = CusumDetector().fit(nom)
    d = np.concatenate(nom)
    assert det.b_ == pytest.approx(d.mean() + 0.5 * d.std())
    assert det.tau_ == pytest.approx(1.1 * det.nominal_max_s_)
    for f in nom:  # never alarms on its own training flights
        assert not det.run(np.arange(f.size), f).alarm.any()
    shifted = 1.0 + 0.1 * np.random.default_rng(9).normal(size=600)
    shifted[300:] += 0.3
    r = det.run(np.arange(600) * 0.02, shifted)
    # a 3-sigma shift keeps S growing: in alarm for most of the shifted part, rarely before it
    assert r.alarm[400:].mean() > 0.9
    assert r.alarm[:300].mean() < 0.2


def test_ewma_matches_lfilter_and_fit():
    lam = 0.05
    x = np.random.default_rng(2).normal(size=300)
    det = EwmaDetector(lam=lam).fit([x])
    r = det.run(np.arange(300.0), x)
    # z_0 = x_0, then z_i = lam x_i + (1 - lam) z_{i-1}
    ref, _ = lfilter([lam], [1.0, -(1.0 - lam)], x[1:], zi=[(1.0 - lam) * x[0]])
    np.testing.assert_allclose(r.statistic[1:], ref, rtol=1e-10, atol=1e-12)
    assert det.mu_z_ == pytest.approx(r.statistic.mean())
    assert det.threshold_ == pytest.approx(det.mu_z_ + 3.0 * det.sigma_z_)


def test_nan_input_keeps_state():
    det = CusumDetector(b=0.5, tau=10.0)
    det.update(2.0, 0.0)
    s = det.statistic
    det.update(np.nan, 1.0)
    assert det.statistic == s
    det.reset()
    assert np.isnan(det.statistic) and not det.alarm and np.isnan(det.alarm_t_s)


def test_tracking_threshold_and_first_alarm_time():
    det = TrackingErrorDetector(margin=1.2).fit([np.array([0.1, 0.3, 0.2]), np.array([0.5, np.nan])])
    assert det.threshold_ == pytest.approx(0.6)
    r = det.run([0.0, 1.0, 2.0, 3.0], [0.1, 0.7, 0.2, 0.9])
    np.testing.assert_array_equal(r.alarm, [False, True, False, True])
    np.testing.assert_array_equal(r.alarm_onsets_s, [1.0, 3.0])
    assert det.alarm_t_s == 1.0


def test_innovation_ratio_gate_is_px4s():
    det = InnovationRatioDetector()
    rows = np.array([[0.2, np.nan, 0.4], [0.9, np.nan, 1.2], [np.nan, np.nan, np.nan], [0.1, 0.3, 0.2]])
    r = det.run([0.0, 0.1, 0.2, 0.3], rows)
    np.testing.assert_array_equal(r.alarm, [False, True, True, False])  # an all-NaN row keeps the state
    assert r.statistic[1] == pytest.approx(1.2)
    det.fit([rows])
    assert det.nominal_exceed_fraction_ == pytest.approx(0.25)
    assert det.threshold == 1.0


def test_fit_rejects_empty():
    with pytest.raises(ValueError):
        CusumDetector().fit([np.array([np.nan])])
    with pytest.raises(ValueError):
        EwmaDetector(lam=0.0)
