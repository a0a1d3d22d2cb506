"""Regime-conditioned scales: recovery of a known heteroscedastic law, batch = scalar."""

import numpy as np
import pytest

from skydrift.regime import CALM_FLOOR_FRACTION, CALM_QUANTILE, FEATURES, SCALE_FLOOR, RegimeScale, features_batch, features_one, fit_regime_scale, unseen_features
from skydrift.synthetic import model_flight


def test_fit_recovers_the_mean_square_law():
    rng = np.random.default_rng(3)
    phi = np.column_stack([rng.uniform(0, 4, 20000), rng.uniform(0, 25, 20000), np.zeros(20000), rng.uniform(0, 0.04, 20000)])
    true = np.array([0.01, 0.02, 0.001, 0.0, 0.5])
    ms = true[0] + phi @ true[1:]
    r = rng.normal(0.0, np.sqrt(ms))
    sc = fit_regime_scale(r * r, phi)
    np.testing.assert_allclose(sc.beta, true, rtol=0.1, atol=2e-4)
    # what the scale predicts is the law's mean square, so normalized residuals have unit variance
    assert np.mean((r / np.sqrt(sc.mean_square(phi))) ** 2) == pytest.approx(1.0, rel=0.03)


def test_unconditioned_scale_is_the_pooled_mean_square():
    sq = np.array([1.0, 2.0, 3.0, 6.0] * 20)
    sc = fit_regime_scale(sq, np.ones((sq.size, len(FEATURES))), conditioned=False)
    assert sc.beta[0] == pytest.approx(3.0) and all(b == 0 for b in sc.beta[1:])


def test_floor_and_scalar_twin():
    sc = RegimeScale((2.0, 1.0, 0.0, 0.5, 3.0))
    phi = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 3.0, 0.1]])
    np.testing.assert_allclose(sc.mean_square(phi), [2.0, 2.0 + 1.0 + 1.5 + 0.3])
    assert sc.mean_square_one((1.0, 2.0, 3.0, 0.1)) == pytest.approx(4.8)
    neg = RegimeScale((2.0, -10.0, 0.0, 0.0, 0.0))  # never below the floor
    assert neg.mean_square_one((1.0, 0, 0, 0)) == pytest.approx(SCALE_FLOOR * 2.0)


def test_features_batch_equals_scalar():
    f = model_flight(50, seed=4, noise_scale=0.01)
    fb = features_batch(f, 0.55)
    for i in (0, 17, 49):
        np.testing.assert_allclose(features_one(f.sample(i), 0.55), fb[i], rtol=1e-12)
    assert fb[3, 1] == pytest.approx(np.sum(f.vel_ned_m_s[3] ** 2))


def test_unseen_regime_named():
    assert unseen_features((10.0, 1.0, 0.0, 0.0), (2.0, 1.0, 1.0, 1.0)) == ["rate_sq"]
    assert unseen_features((1.0, 1.0, 0.0, 0.0), (2.0, 1.0, 1.0, 1.0)) == []


def _calm_cluster_fit():
    """90 % of the samples on a steep law through 0, 10 % calm ones well above it: nnls
    follows the steep law and, alone, would give the calm samples next to no scale."""
    rng = np.random.default_rng(11)
    n = 5000
    calm = np.arange(n) < n // 10
    phi = np.zeros((n, len(FEATURES)))
    phi[:, 2] = np.where(calm, 1e-3, rng.uniform(1.0, 100.0, n))
    y = np.where(calm, 0.05, 0.01 * phi[:, 2])
    return phi, y, calm


def test_a_fit_that_under_predicts_the_calm_samples_is_lifted_to_half_their_level():
    phi, y, calm = _calm_cluster_fit()
    sc = fit_regime_scale(y, phi)
    predicted = sc.mean_square(phi[calm])
    assert np.all(predicted >= CALM_FLOOR_FRACTION * 0.05 * (1 - 1e-9))
    # the steep law is still followed where it holds (refitted above the raised calm level)
    steep = ~calm
    assert np.median(sc.mean_square(phi[steep]) / y[steep]) == pytest.approx(1.0, rel=0.05)


def test_the_scale_never_falls_below_the_calmest_calibration_level():
    rng = np.random.default_rng(5)
    n = 4000
    phi = np.column_stack([rng.uniform(0.5, 4, n), rng.uniform(1, 25, n), np.zeros(n), rng.uniform(0.01, 0.04, n)])
    ms = 0.001 + phi @ np.array([0.02, 0.001, 0.0, 0.5])
    r = rng.normal(0.0, np.sqrt(ms))
    sc = fit_regime_scale(r * r, phi)
    b = np.asarray(sc.beta)
    fitted = b[0] + phi @ b[1:]
    assert sc.floor == pytest.approx(np.quantile(fitted, CALM_QUANTILE), rel=1e-9)
    # a regime calmer than anything calibration saw gets the floor, not an extrapolation
    assert sc.mean_square(np.zeros((1, len(FEATURES))))[0] == pytest.approx(sc.floor)
    assert sc.mean_square_one((0.0, 0.0, 0.0, 0.0)) == pytest.approx(sc.floor)
    assert sc.floor > b[0]


def test_scale_list_form_round_trips_and_reads_profiles_without_a_floor():
    sc = RegimeScale((2.0, 1.0, 0.0, 0.5, 3.0), 2.5)
    assert RegimeScale.from_list(sc.to_list()) == sc
    old = RegimeScale.from_list([2.0, 1.0, 0.0, 0.5, 3.0])
    assert old.floor is None and old.lower == pytest.approx(SCALE_FLOOR * 2.0)
    assert old.to_list() == [2.0, 1.0, 0.0, 0.5, 3.0]
