"""Baseline detectors that stability drift is compared with, on exactly the same runs.

The detectors a user would otherwise pick, as streaming objects (``update(x, t_s)``,
properties ``statistic``, ``threshold``, ``alarm``, ``alarm_t_s``; ``reset()``) with a
batch ``run`` that loops over ``update`` (so batch and streaming give the same numbers)
and, where a level is learned, ``fit(nominal)`` on healthy flights only:

* ``InnovationRatioDetector`` -- the residual-based detector of the paper: the EKF
  innovation test ratios that PX4 reports in ESTIMATOR_STATUS (velocity, horizontal
  and vertical position, ...); PX4 rejects a measurement when its ratio exceeds 1, so
  the alarm is ``max ratio > 1``. Nothing is learned.
* ``TrackingErrorDetector`` -- the observable tracking error |estimated position -
  position setpoint| (m) above a level learned as ``margin * max`` over nominal flights.
* ``CusumDetector`` -- one-sided CUSUM on the divergence D_t, as SAVIOR (Quinonez et
  al., USENIX Security 2020): S <- max(0, S + D - b), alarm when S > tau; the drift
  ``b = mean(D) + k * std(D)`` and ``tau = margin * max S`` come from nominal flights.
* ``EwmaDetector`` -- exponentially weighted moving average z <- lam*D + (1-lam)*z of
  the divergence, alarm when z > mean(z) + L*std(z) measured on nominal flights.

A NaN input (a gap, a missing message) leaves the state unchanged, as filterpy's
``update(None)`` does.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NotCalibratedError
from .metrics import alarm_onsets

Array = NDArray[np.float64]

__all__ = [
    "BaselineResult",
    "InnovationRatioDetector",
    "TrackingErrorDetector",
    "CusumDetector",
    "EwmaDetector",
]


@dataclass(frozen=True)
class BaselineResult:
    """A baseline detector run over one flight.

    Attributes
    ----------
    t_s : array (N,)
        Sample times (s).
    statistic : array (N,)
        Detector statistic after each update (unit of the detector's input).
    alarm : array of bool (N,)
        Alarm state after each update.
    threshold : float
        Level the statistic was compared with.
    """

    t_s: Array
    statistic: Array
    alarm: NDArray[np.bool_]
    threshold: float

    @property
    def alarm_onsets_s(self) -> Array:
        """Times (s) at which the alarm switched on."""
        return alarm_onsets(self.t_s, self.alarm)

    def first_alarm_s(self, after_s: float = -np.inf) -> float:
        """First time (s) at or after ``after_s`` in alarm, ``nan`` if never."""
        idx = np.flatnonzero(self.alarm & (self.t_s >= after_s))
        return float(self.t_s[idx[0]]) if idx.size else float("nan")


class _Streaming(ABC):
    """Shared plumbing: alarm bookkeeping and a batch ``run`` over ``update``."""

    name = "baseline"

    def __init__(self) -> None:
        self._statistic = float("nan")
        self._alarm = False
        self._alarm_t_s = float("nan")

    # -- what each detector defines ----------------------------------------------------------
    @abstractmethod
    def _step(self, x: ArrayLike) -> float | None:
        """Advance the statistic with one input; return it, or None to skip the input."""

    @abstractmethod
    def _reset_state(self) -> None:
        """Forget the statistic's state."""

    @property
    @abstractmethod
    def threshold(self) -> float:
        """Alarm level of the statistic."""

    # -- streaming API -----------------------------------------------------------------
    def update(self, x: ArrayLike, t_s: float = float("nan")) -> None:
        """Feed one input (see the class docstring for its unit); NaN keeps the state.

        Parameters
        ----------
        x : float or array
            Detector input for this cycle.
        t_s : float
            Time of the input (s); recorded as ``alarm_t_s`` when the first alarm fires.
        """
        thr = self.threshold  # raises NotCalibratedError before anything changes
        stat = self._step(x)
        if stat is None:
            return
        self._statistic = stat
        self._alarm = bool(stat > thr)
        if self._alarm and not np.isfinite(self._alarm_t_s):
            self._alarm_t_s = float(t_s)

    def reset(self) -> None:
        """Start over (a new flight); what ``fit`` learned is kept."""
        self._reset_state()
        self._statistic = float("nan")
        self._alarm = False
        self._alarm_t_s = float("nan")

    @property
    def statistic(self) -> float:
        """Current statistic (``nan`` before the first valid input)."""
        return self._statistic

    @property
    def alarm(self) -> bool:
        """True while the statistic is above the threshold."""
        return self._alarm

    @property
    def alarm_t_s(self) -> float:
        """Time (s) of the first alarm since the last reset, ``nan`` if none."""
        return self._alarm_t_s

    def run(self, t_s: ArrayLike, x: ArrayLike) -> BaselineResult:
        """Reset, feed a whole flight sample by sample, and return the trace.

        Parameters
        ----------
        t_s : array (N,)
            Sample times (s).
        x : array (N,) or (N, k)
            Inputs, one row per sample.
        """
        t = np.asarray(t_s, dtype=float)
        xs = np.asarray(x, dtype=float)
        if xs.shape[0] != t.shape[0]:
            raise ValueError(f"t_s has {t.shape[0]} samples but x has {xs.shape[0]}")
        self.reset()
        stat = np.full(t.shape, np.nan)
        alarm = np.zeros(t.shape, dtype=bool)
        for i in range(t.shape[0]):
            self.update(xs[i], t[i])
            stat[i] = self._statistic
            alarm[i] = self._alarm
        return BaselineResult(t_s=t, statistic=stat, alarm=alarm, threshold=self.threshold)


def _finite_flights(flights: Iterable[ArrayLike]) -> list[Array]:
    out = [np.asarray(f, dtype=float).ravel() for f in flights]
    out = [f for f in out if f.size]
    if not out or not any(np.isfinite(f).any() for f in out):
        raise ValueError("fit needs at least one nominal flight with finite values")
    return out


class InnovationRatioDetector(_Streaming):
    """Residual baseline: alarm when any EKF innovation test ratio exceeds ``limit`` (PX4: 1).

    Parameters
    ----------
    limit : float
        Test-ratio gate (dimensionless); PX4 rejects a measurement above 1.

    Input of ``update``: one row of test ratios (k,) (NaN entries ignored).
    """

    name = "residual"

    def __init__(self, limit: float = 1.0) -> None:
        super().__init__()
        self.limit = float(limit)

    @property
    def threshold(self) -> float:
        return self.limit

    def fit(self, nominal: Iterable[ArrayLike]) -> "InnovationRatioDetector":
        """Record how often nominal flights exceed the gate (the gate itself is fixed by PX4).

        Sets ``nominal_exceed_fraction_`` (fraction of nominal rows with max ratio > limit).
        """
        rows = [np.atleast_2d(np.asarray(f, dtype=float)) for f in nominal]
        rows = [r for r in rows if r.size]
        if not rows:
            raise ValueError("fit needs at least one nominal flight")
        m = np.concatenate([np.nanmax(np.where(np.isfinite(r), r, -np.inf), axis=1) for r in rows])
        self.nominal_exceed_fraction_ = float(np.mean(m > self.limit))
        return self

    def _step(self, x: ArrayLike) -> float | None:
        r = np.asarray(x, dtype=float).ravel()
        r = r[np.isfinite(r)]
        return float(r.max()) if r.size else None

    def _reset_state(self) -> None:
        pass


class TrackingErrorDetector(_Streaming):
    """Tracking-error monitor: alarm when |estimated position - setpoint| (m) exceeds ``threshold_``.

    Parameters
    ----------
    margin : float
        ``threshold_ = margin * max`` of the error over the nominal flights given to ``fit``.
    threshold_m : float or None
        A fixed level (m) instead of fitting.
    """

    name = "tracking"

    def __init__(self, margin: float = 1.1, threshold_m: float | None = None) -> None:
        super().__init__()
        self.margin = float(margin)
        if threshold_m is not None:
            self.threshold_ = float(threshold_m)

    @property
    def threshold(self) -> float:
        if not hasattr(self, "threshold_"):
            raise NotCalibratedError("TrackingErrorDetector is not fitted: call fit(nominal_errors) or pass threshold_m")
        return self.threshold_

    def fit(self, nominal: Iterable[ArrayLike]) -> "TrackingErrorDetector":
        """Learn ``threshold_`` (m) from nominal tracking errors (one array per flight)."""
        flights = _finite_flights(nominal)
        self.nominal_max_m_ = float(max(np.nanmax(f) for f in flights if np.isfinite(f).any()))
        self.threshold_ = self.margin * self.nominal_max_m_
        return self

    def _step(self, x: ArrayLike) -> float | None:
        v = float(np.asarray(x, dtype=float).ravel()[0])
        return v if np.isfinite(v) else None

    def _reset_state(self) -> None:
        pass


class CusumDetector(_Streaming):
    """One-sided CUSUM on the divergence D_t (SAVIOR): S <- max(0, S + D - b), alarm when S > tau.

    Parameters
    ----------
    k_sigma : float
        Drift ``b_ = mean(D) + k_sigma * std(D)`` over nominal flights.
    margin : float
        ``tau_ = margin * max S`` reached on the nominal flights.
    b, tau : float or None
        Fixed drift and threshold (unit of D) instead of fitting.
    """

    name = "cusum"

    def __init__(self, k_sigma: float = 0.5, margin: float = 1.1, b: float | None = None, tau: float | None = None) -> None:
        super().__init__()
        self.k_sigma = float(k_sigma)
        self.margin = float(margin)
        if b is not None and tau is not None:
            self.b_ = float(b)
            self.tau_ = float(tau)
        self._s = 0.0

    @property
    def threshold(self) -> float:
        if not hasattr(self, "tau_"):
            raise NotCalibratedError("CusumDetector is not fitted: call fit(nominal_divergences) or pass b and tau")
        return self.tau_

    def fit(self, nominal: Iterable[ArrayLike]) -> "CusumDetector":
        """Learn ``b_`` and ``tau_`` from nominal divergence series (one array per flight)."""
        flights = _finite_flights(nominal)
        d = np.concatenate(flights)
        d = d[np.isfinite(d)]
        self.b_ = float(d.mean() + self.k_sigma * d.std())
        s_max = 0.0
        for f in flights:
            s = 0.0
            for v in f:
                if np.isfinite(v):
                    s = max(0.0, s + v - self.b_)
                    s_max = max(s_max, s)
        self.nominal_max_s_ = s_max
        # A nominal set whose S never leaves 0 would give tau = 0: alarm on any excess over b.
        self.tau_ = self.margin * s_max if s_max > 0 else float(self.k_sigma * d.std() + np.finfo(float).eps)
        return self

    def _step(self, x: ArrayLike) -> float | None:
        v = float(np.asarray(x, dtype=float).ravel()[0])
        if not np.isfinite(v):
            return None
        self._s = max(0.0, self._s + v - self.b_)
        return self._s

    def _reset_state(self) -> None:
        self._s = 0.0


class EwmaDetector(_Streaming):
    """EWMA chart on the divergence D_t: z <- lam*D + (1-lam)*z, alarm when z > mean(z) + L*std(z).

    Parameters
    ----------
    lam : float
        Smoothing weight in (0, 1]; 0.02 at 50 Hz is a memory of about 1 s.
    n_sigma : float
        L, in standard deviations of z measured on nominal flights.
    """

    name = "ewma"

    def __init__(self, lam: float = 0.02, n_sigma: float = 3.0) -> None:
        super().__init__()
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lam must be in (0, 1], got {lam}")
        self.lam = float(lam)
        self.n_sigma = float(n_sigma)
        self._z = float("nan")

    @property
    def threshold(self) -> float:
        if not hasattr(self, "threshold_"):
            raise NotCalibratedError("EwmaDetector is not fitted: call fit(nominal_divergences)")
        return self.threshold_

    def fit(self, nominal: Iterable[ArrayLike]) -> "EwmaDetector":
        """Learn ``mu_z_``, ``sigma_z_`` and ``threshold_`` from nominal divergence series."""
        flights = _finite_flights(nominal)
        zs = []
        for f in flights:
            z = float("nan")
            for v in f:
                if np.isfinite(v):
                    z = v if not np.isfinite(z) else self.lam * v + (1.0 - self.lam) * z
                    zs.append(z)
        za = np.asarray(zs)
        self.mu_z_ = float(za.mean())
        self.sigma_z_ = float(za.std())
        self.threshold_ = self.mu_z_ + self.n_sigma * self.sigma_z_
        return self

    def _step(self, x: ArrayLike) -> float | None:
        v = float(np.asarray(x, dtype=float).ravel()[0])
        if not np.isfinite(v):
            return None
        self._z = v if not np.isfinite(self._z) else self.lam * v + (1.0 - self.lam) * self._z
        return self._z

    def _reset_state(self) -> None:
        self._z = float("nan")


def fit_all(
    nominal_divergence: Sequence[ArrayLike],
    nominal_tracking_error_m: Sequence[ArrayLike],
    nominal_ratios: Sequence[ArrayLike] | None = None,
) -> dict[str, _Streaming]:
    """The four baselines with their default settings, fitted on nominal flights only."""
    out: dict[str, _Streaming] = {}
    res = InnovationRatioDetector()
    if nominal_ratios:
        try:
            res.fit(nominal_ratios)
        except ValueError:
            pass
    out["residual"] = res
    out["tracking"] = TrackingErrorDetector().fit(nominal_tracking_error_m)
    out["cusum"] = CusumDetector().fit(nominal_divergence)
    out["ewma"] = EwmaDetector().fit(nominal_divergence)
    return out
