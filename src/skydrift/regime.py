"""Flight regime: nominal residual scales that follow the manoeuvre instead of a pooled constant.

An aggressive manoeuvre makes every model residual larger (unmodelled motor lag,
rotor drag, estimator lag grow with rate and speed).  A single pooled nominal RMS
then either hides attacks in calm flight or flags the manoeuvre.  So the nominal
mean square of each group's residual is modelled as a non-negative linear function
of regime features learned in calibration,

    E[|r_g|^2 / d_g | regime] = beta_0 + sum_j beta_j phi_j,   beta >= 0,

fitted by non-negative least squares (``scipy.optimize.nnls``) on nominal flights,
and each residual is divided by ``sqrt`` of that prediction.  Features (``FEATURES``),
all at the arriving sample: squared body rate |w|^2 (rad^2/s^2), squared speed
|v|^2 (m^2/s^2), squared rate setpoint |w_sp|^2 (0 where unknown) and squared
collective-thrust deviation from hover (thrust - hover)^2.

A feature beyond ``UNSEEN_MARGIN`` times the largest value calibration saw means the
vehicle flies a regime calibration never saw: the warning says so (``regime_unseen``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from . import kernel

from .samples import Sample, SampleArrays

Array = NDArray[np.float64]

FEATURES = ("rate_sq", "speed_sq", "rate_sp_sq", "thrust_dev_sq")
"""Regime features (see the module docstring)."""
UNSEEN_MARGIN = 1.5
"""A feature above this factor times its calibration maximum is an unseen regime."""
SCALE_FLOOR = 0.25
"""The conditioned mean square never falls below this fraction of the calm-flight value beta_0."""
CALM_QUANTILE = 0.1
"""``fit_regime_scale``: the calmest fraction of the calibration samples (by fitted level);
their fitted level at this quantile is the scale's ``floor``."""
CALM_FLOOR_FRACTION = 0.5
"""``fit_regime_scale``: their fitted level is at least this fraction of their actual mean square."""


def features_batch(samples: SampleArrays, hover_thrust: float) -> Array:
    """(N, 4) regime features of every sample."""
    w = samples.omega_frd_rad_s
    v = samples.vel_ned_m_s
    sp = np.nan_to_num(samples.rate_sp_frd_rad_s, nan=0.0)
    out = np.empty((len(w), len(FEATURES)))
    # component by component (x^2 + y^2) + z^2: the order of ``np.sum`` over 3, without its per-row cost
    for col, a in enumerate((w, v, sp)):
        sq = a * a
        np.add(sq[:, 0], sq[:, 1], out=out[:, col])
        out[:, col] += sq[:, 2]
    out[:, 3] = (samples.thrust - hover_thrust) ** 2
    return out


def features_one(sample: Sample, hover_thrust: float) -> tuple[float, float, float, float]:
    """Scalar twin of ``features_batch`` for one sample."""
    return features_flat(sample.flat(), sample.thrust, hover_thrust)


def features_flat(x: tuple[float, ...], thrust: float, hover_thrust: float) -> tuple[float, float, float, float]:
    """``features_one`` on a sample's ``Sample.flat()`` tuple ``x`` and its ``thrust`` (``kernel.features``,
    the streaming detector's form)."""
    return kernel.features(np.asarray(x, dtype=float), float(thrust), float(hover_thrust))


@dataclass(frozen=True)
class RegimeScale:
    """Regime-conditioned nominal mean square of one group's residual (per component).

    Attributes
    ----------
    beta : (1 + len(FEATURES)) non-negative coefficients: calm-flight mean square, then
        one per feature (residual unit^2 per feature unit).
    floor : the least mean square it predicts (residual unit^2): the fitted level of the
        calmest calibration samples (``fit_regime_scale``); None (profiles before it) =
        ``SCALE_FLOOR`` times ``beta[0]``.
    """

    beta: tuple[float, ...]
    floor: float | None = None

    @property
    def lower(self) -> float:
        """The mean square's lower bound (see ``floor``)."""
        return SCALE_FLOOR * self.beta[0] if self.floor is None else self.floor

    def mean_square(self, phi: Array, finite_columns: tuple[bool, ...] | None = None) -> Array:
        """Nominal mean square per component at regime features ``phi`` (N, 4).

        Summed term by term in the order of ``mean_square_one`` (so both give the same
        numbers); ``finite_columns`` (``phi``'s columns known to be all finite) lets a term
        with a zero coefficient be skipped, which changes nothing there (x + 0 * p == x).
        """
        b = self.beta
        x = np.asarray(phi, dtype=float)
        ms = np.full(x.shape[0], float(b[0]))
        for j, bj in enumerate(b[1:]):
            if bj == 0.0 and finite_columns is not None and finite_columns[j]:
                continue
            ms += bj * x[:, j]
        return np.maximum(ms, self.lower)

    def mean_square_one(self, phi: tuple[float, float, float, float]) -> float:
        """Scalar twin of ``mean_square`` (``kernel.mean_square``, the streaming detector's form)."""
        b = [float(v) for v in self.beta]
        return kernel.mean_square(*b, float(self.lower), *(float(p) for p in phi))

    def to_list(self) -> list[float]:
        """``beta`` then, when set, ``floor`` (the profile's form)."""
        return list(self.beta) + ([] if self.floor is None else [self.floor])

    @classmethod
    def from_list(cls, values: list[float] | tuple[float, ...]) -> "RegimeScale":
        """Inverse of ``to_list`` (5 values: a profile from before ``floor``)."""
        v = [float(x) for x in values]
        return cls(tuple(v[:1 + len(FEATURES)]), v[1 + len(FEATURES)] if len(v) > 1 + len(FEATURES) else None)


def fit_regime_scale(sq_per_component: Array, phi: Array, conditioned: bool = True) -> RegimeScale:
    """Fit ``RegimeScale`` to nominal squared residuals (per component, (M,)) and features (M, 4).

    ``conditioned=False`` keeps a constant scale (the pooled mean square).
    """
    y = np.asarray(sq_per_component, dtype=float)
    x = np.asarray(phi, dtype=float)
    ok = np.isfinite(y) & np.isfinite(x).all(axis=1)
    y, x = y[ok], x[ok]
    if y.size == 0:
        raise ValueError("no nominal residuals to fit a scale to")
    pooled = float(np.mean(y))
    floor = max(pooled * 1e-6, 1e-18)
    if not conditioned or y.size < 50:
        return RegimeScale((max(pooled, floor),) + (0.0,) * len(FEATURES))
    # Columns scaled to unit mean so nnls is well conditioned; coefficients mapped back.
    colscale = np.maximum(np.mean(np.abs(x), axis=0), 1e-12)
    a = np.column_stack((np.ones(y.size), x / colscale))
    beta, _ = nnls(a, y)
    # The fit must not under-predict the calmest samples.  Features that are never zero in
    # flight (a hover's rate setpoint is noise of ~1e-5 rad^2/s^2) can carry the whole fit,
    # so that nnls puts beta_0 near 0 and a sample whose features happen to be smaller than
    # usual gets a scale of almost nothing (RflyMAD HIL hovers: beta_0 of 4e-9 against a
    # calm mean square of 1e-3, a 57-sigma "excess" from one sample of ordinary noise).  So
    # where the fitted level of the calmest ``CALM_QUANTILE`` of the samples is below
    # ``CALM_FLOOR_FRACTION`` of their actual mean square, beta_0 is raised by the
    # difference and the feature coefficients are refitted above it (a fit that describes
    # the calm samples is left as it is).
    pred = a @ beta
    calm = pred <= np.quantile(pred, CALM_QUANTILE)
    shortfall = CALM_FLOOR_FRACTION * float(np.mean(y[calm])) - float(np.mean(pred[calm]))
    if shortfall > 0.0:
        b0 = float(beta[0]) + shortfall
        slopes, _ = nnls(a[:, 1:], y - b0)
        beta = np.r_[b0, slopes]
    beta = np.r_[beta[0], beta[1:] / colscale]
    beta[0] = max(beta[0], floor)
    # Nor is a regime calmer than the calmest calibration saw extrapolated below it.
    lowest = float(np.quantile(beta[0] + x @ beta[1:], CALM_QUANTILE))
    return RegimeScale(tuple(float(b) for b in beta), max(lowest, SCALE_FLOOR * float(beta[0])))


def unseen_features(phi_one: tuple[float, ...], phi_max: tuple[float, ...]) -> list[str]:
    """Names of the features beyond ``UNSEEN_MARGIN`` times what calibration saw."""
    return [name for name, v, m in zip(FEATURES, phi_one, phi_max) if math.isfinite(m) and v > UNSEEN_MARGIN * m and v > 1e-9]
