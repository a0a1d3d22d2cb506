"""Sequential decision on the drift excess: a CUSUM whose alarm level is set by a false-alarm rate.

The default rule does not wait out a learned persistence.  The combined drift excess
``Z_t`` (the largest group z-score, see ``detector``) is accumulated by a one-sided
CUSUM on the vehicle clock (Page 1954):

    S_t = max(0, S_{t-1} + (Z_t - kappa) * dt_t)          [sigma * s]

with ``kappa`` the allowance (the paper's alpha: only drift beyond mu + alpha sigma
accumulates) and ``dt_t`` the sample interval (capped at ``DT_CAP_INTERVALS`` nominal
intervals, so a gap adds nothing).  A warning fires when ``S_t`` exceeds ``h``.

``h`` is set from the nominal flights for a stated false-alarm rate (warnings per
flight hour, the reciprocal of the average run length): the peaks of the CUSUM's
excursions above zero on nominal data are counted per hour, their upper tail is
modelled as exponential (peaks over a threshold, the standard extreme-value model
for the maxima of such excursions), and ``h`` solves rate(h) = target.  It is never
below ``MIN_MARGIN`` times the largest nominal peak, so the calibration flights
themselves never warn.  The fitted tail gives the expected false-alarm rate at
``h``, reported in the profile.

Beside the CUSUM, a limit on the excess itself (a combined Shewhart-CUSUM scheme, Lucas
1982): a warning also fires when ``Z_t`` has stayed above ``z_limit`` for ``LIMIT_HOLD_S``
on the vehicle clock.  The CUSUM is made for slow drifts (it accumulates small excesses,
and caps each sample's share); an abrupt fault — a motor failing, a vehicle out of
control within 3 s — gives an excess far beyond anything nominal at once, and a limit
sees it without waiting for the sum.  ``z_limit`` is set like ``h``, from the peaks of
the nominal excursions of ``Z_t`` above ``kappa``, and the false-alarm rate asked for
is shared between the two tests (``LIMIT_SHARE``), so that the combination, not each
test, has the stated rate.  The hold makes one odd sample (a telemetry glitch: PX4
no-lockstep SITL logs one-sample pitch rates of 4 rad/s in nominal flight) unable to
fire it alone; at the slowest supported state rates (10 Hz) it is two samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import kernel

Array = NDArray[np.float64]

DT_CAP_INTERVALS = 2.0
"""An interval counts at most this many nominal intervals in the CUSUM."""
TAIL_QUANTILE = 0.8
"""Excursion peaks above this quantile form the fitted tail."""
MIN_MARGIN = 1.2
"""h is at least this factor times the largest nominal excursion peak."""
MIN_TAIL_PEAKS = 5
LIMIT_SHARE = 0.5
"""Share of the false-alarm rate given to the limit on the excess (the CUSUM has the rest)."""
LIMIT_HOLD_S = 0.1
"""The excess must stay above its limit this long (s, vehicle clock) before it warns."""


def cusum_batch(z: Array, dt_s: Array, kappa: float, segment: NDArray[np.int64]) -> Array:
    """CUSUM path over a flight; NaN excess adds nothing; a new segment restarts at 0.

    The exact twin of ``Cusum.update``, value for value: between two clamps at zero the
    recursion is a plain running sum, which ``np.cumsum`` computes with the same
    additions in the same order; only the excursions above zero are visited one by one
    (``_cusum_excursions``).  When excursions are so many that visiting them costs more
    than the recursion itself, the recursion runs as a loop (``_cusum_loop``).
    """
    inc = (np.asarray(z, dtype=float) - kappa) * np.asarray(dt_s, dtype=float)
    seg = np.asarray(segment)
    # a NaN increment adds nothing: s + 0.0 == s for every s the path can hold (>= 0, inf, NaN)
    x = np.where(np.isnan(inc), 0.0, inc)
    if not len(x):
        return np.zeros(0)
    # How many excursions: S = C - min(0, running min of C) (C the running sum) is the
    # recursion's closed form; in floating point it is only an estimate, used here to choose.
    with np.errstate(invalid="ignore"):  # inf - inf: an estimate only
        c = np.cumsum(x)
        pos = (c - np.minimum(np.minimum.accumulate(c), 0.0)) > 0.0
    n_exc = int(np.count_nonzero(pos[1:] & ~pos[:-1])) + int(pos[0]) + len(np.flatnonzero(seg[1:] != seg[:-1]))
    if n_exc * EXCURSION_COST_SAMPLES > len(x):
        return _cusum_loop(x, seg)
    return _cusum_excursions(x, seg, np.flatnonzero(x > 0.0))


EXCURSION_COST_SAMPLES = 32
"""``cusum_batch``: one excursion visited costs about as much as this many samples of the loop."""


def _cusum_loop(x: Array, seg: NDArray[np.int64]) -> Array:
    """The recursion sample by sample (increments ``x`` without NaN)."""
    out = np.zeros(len(x))
    s = 0.0
    last_seg = None
    for i, (xi, sg) in enumerate(zip(x.tolist(), seg.tolist())):
        if sg != last_seg:
            s = 0.0
            last_seg = sg
        s = s + xi
        if s < 0.0:
            s = 0.0
        out[i] = s
    return out


def _cusum_excursions(x: Array, seg: NDArray[np.int64], up_idx: NDArray[np.int64]) -> Array:
    """The recursion excursion by excursion: S is 0 until an increment is positive; from there
    it is the running sum of the increments until it goes below 0 (clamped: 0 again) or the
    segment ends."""
    n = len(x)
    out = np.zeros(n)
    seg_ends = np.r_[np.flatnonzero(seg[1:] != seg[:-1]) + 1, n]
    cursor = 0  # S is 0 just before ``cursor`` (or ``cursor`` starts a segment)
    while True:
        j = int(np.searchsorted(up_idx, cursor))
        if j == up_idx.size:
            return out
        t = int(up_idx[j])
        end = int(seg_ends[np.searchsorted(seg_ends, t, side="right")])
        s = 0.0
        chunk = 256
        while True:
            stop = min(end, t + chunk)
            # [s, x_t, x_t+1, ...] summed left to right: s + x_t, (s + x_t) + x_t+1, ... as the recursion
            with np.errstate(invalid="ignore"):  # inf - inf is NaN, as in the recursion
                c = np.cumsum(np.concatenate(((s,), x[t:stop])))[1:]
            below = c < 0.0
            m = int(np.argmax(below))
            if below[m]:
                out[t:t + m] = c[:m]
                cursor = t + m + 1  # clamped to 0 at t + m (``out`` is already 0 there)
                break
            out[t:stop] = c
            if stop == end:
                cursor = end
                break
            s = float(c[-1])
            t = stop
            chunk *= 2


class Cusum:
    """Streaming one-sided CUSUM (see the module docstring); ``value`` is S_t."""

    def __init__(self, kappa: float) -> None:
        self.kappa = float(kappa)
        self.reset()

    def reset(self) -> None:
        """S = 0."""
        self.value = 0.0

    def update(self, z: float, dt_s: float) -> float:
        """Add one excess ``z`` over ``dt_s`` (s); NaN adds nothing; returns S_t."""
        self.value = kernel.cusum_step(self.value, float(z), self.kappa, float(dt_s))
        return self.value


def excursion_peaks(s: Array) -> Array:
    """Peak height of every excursion of a CUSUM path above zero."""
    s = np.asarray(s, dtype=float)
    pos = s > 0
    if not pos.any():
        return np.zeros(0)
    edges = np.flatnonzero(np.diff(np.r_[0, pos.astype(np.int8), 0]))
    return np.array([s[a:b].max() for a, b in zip(edges[::2], edges[1::2])])


@dataclass(frozen=True)
class AlarmLevel:
    """The CUSUM alarm level and what it means on nominal data.

    Attributes
    ----------
    h : alarm level (sigma * s).
    target_per_hour : the false-alarm rate asked for (warnings per flight hour).
    expected_per_hour : the fitted tail's false-alarm rate at ``h``.
    max_nominal_peak : largest excursion peak seen in calibration.
    tail_threshold, tail_scale : the exponential tail's threshold u and mean excess beta.
    rate_above_threshold_per_hour : excursions above u per nominal hour.
    nominal_hours : hours of nominal flight behind the fit.
    """

    h: float
    target_per_hour: float
    expected_per_hour: float
    max_nominal_peak: float
    tail_threshold: float
    tail_scale: float
    rate_above_threshold_per_hour: float
    nominal_hours: float

    @property
    def average_run_length_h(self) -> float:
        """Expected nominal flight time between false warnings (hours)."""
        return 1.0 / self.expected_per_hour if self.expected_per_hour > 0 else math.inf


def fit_alarm_level(peaks: Array, nominal_hours: float, target_per_hour: float, min_h: float) -> AlarmLevel:
    """Alarm level for ``target_per_hour`` false warnings from nominal excursion peaks.

    Parameters
    ----------
    peaks : excursion peaks of the nominal CUSUM paths (sigma * s).
    nominal_hours : flight time they come from (h).
    target_per_hour : false warnings per flight hour to allow (> 0).
    min_h : lower bound for h (sigma * s).
    """
    if not target_per_hour > 0:
        raise ValueError(f"target false-alarm rate must be > 0 per hour, got {target_per_hour!r}")
    p = np.sort(np.asarray(peaks, dtype=float))
    hours = max(float(nominal_hours), 1e-9)
    peak_max = float(p[-1]) if p.size else 0.0
    if p.size >= MIN_TAIL_PEAKS:
        u = float(np.quantile(p, TAIL_QUANTILE))
        tail = p[p > u]
        if tail.size < 2:
            tail = p[-2:]
            u = float(p[-3]) if p.size >= 3 else 0.0
        beta = max(float(np.mean(tail - u)), 1e-9)
        lam_u = tail.size / hours
    else:  # too few excursions for a tail: exponential through what there is
        u = 0.0
        beta = max(peak_max, min_h, 1e-9)
        lam_u = max(p.size, 1) / hours
    h_tail = u + beta * math.log(lam_u / target_per_hour) if lam_u > target_per_hour else u
    h = max(h_tail, MIN_MARGIN * peak_max, float(min_h))
    expected = lam_u * math.exp(-(h - u) / beta)
    return AlarmLevel(h=float(h), target_per_hour=float(target_per_hour), expected_per_hour=float(expected),
                      max_nominal_peak=peak_max, tail_threshold=u, tail_scale=beta,
                      rate_above_threshold_per_hour=lam_u, nominal_hours=hours)


def excess_peaks(z: Array, kappa: float, segment: NDArray[np.int64]) -> Array:
    """Peaks of the excursions of the excess ``z`` above ``kappa``, as heights above ``kappa``.

    NaN (windows filling) ends an excursion, and so does a new segment.
    """
    w = np.asarray(z, dtype=float) - kappa
    w = np.where(np.isfinite(w) & (w > 0.0), w, 0.0)
    seg = np.asarray(segment)
    bounds = np.r_[0, np.flatnonzero(seg[1:] != seg[:-1]) + 1, len(w)]
    parts = [excursion_peaks(w[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    return np.concatenate(parts) if parts else np.zeros(0)


def held_batch(clock_s: Array, condition: NDArray[np.bool_], hold_s: float) -> NDArray[np.bool_]:
    """Where ``condition`` has held without a break for at least ``hold_s`` (s) on ``clock_s``.

    The batch twin of ``Hold``: within each run of true values, true from the first
    sample whose time is ``hold_s`` or more after the run's first sample.
    """
    cond = np.asarray(condition, dtype=bool)
    t = np.asarray(clock_s, dtype=float)
    if not cond.any():
        return np.zeros(cond.size, dtype=bool)
    # each sample's run start: the index of the last false-to-true edge at or before it
    first = cond.copy()
    first[1:] &= ~cond[:-1]
    run_start = np.maximum.accumulate(np.where(first, np.arange(cond.size), 0))
    # the same comparison as ``Hold.update``: time since the run's first sample >= hold_s
    return cond & (t - t[run_start] >= hold_s)


class Hold:
    """Streaming: has a condition held without a break for ``hold_s`` (s)?"""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = float(hold_s)
        self.reset()

    def reset(self) -> None:
        """No run in progress."""
        self.since: float | None = None

    def update(self, clock_s: float, condition: bool) -> bool:
        """Feed the condition at time ``clock_s``; True when it has held for ``hold_s``."""
        if not condition:
            self.since = None
            return False
        if self.since is None:
            self.since = clock_s
        return clock_s - self.since >= self.hold_s
