"""Divergence D_t, stability drift SD_t, threshold T and the warning rule (paper eqs. 2-5).

* Residual (12 components, the measured minus the predicted next state):
  position (3, m, NED), velocity (3, m/s, NED), attitude (3, rad, rotation vector in
  the predicted body frame), body rate (3, rad/s, FRD).
* Divergence D_t (eq. 2), two norms:

  - ``"plain"``: the Euclidean norm of the 12 residuals, as the paper writes it
    (mixes m, m/s, rad and rad/s; dominated by whatever is largest);
  - ``"normalized"``: each residual divided by its nominal RMS learned in
    calibration, ``D = sqrt(mean_i (r_i / s_i)^2)`` (about 1 in nominal flight,
    every component weighs alike).

* SD_t (eq. 3): mean of the last k divergences of the current gap-free segment;
  undefined (NaN) until k values are in the window.
* T = mu_SD + alpha * sigma_SD (eq. 4) from nominal SD values.
* Warning (eq. 5): SD_t > T, held for ``min_duration_s``; one event per crossing;
  the rule re-arms after SD stayed at or below T for ``rearm_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from . import frames, kernel
from .errors import NotCalibratedError

N_RESIDUALS = 12
GROUPS: dict[str, slice] = {
    "position": slice(0, 3),
    "velocity": slice(3, 6),
    "attitude": slice(6, 9),
    "rate": slice(9, 12),
}
GROUP_NAMES = tuple(GROUPS)
DOMAIN = {"position": "translational", "velocity": "translational", "attitude": "rotational", "rate": "rotational"}
RESIDUAL_NAMES = (
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s",
    "att_x_rad", "att_y_rad", "att_z_rad", "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",
)
NORMS = ("plain", "normalized")


def residuals_batch(measured_pos, measured_vel, measured_q, measured_w, pred) -> NDArray[np.float64]:
    """(N, 12) residuals x_{t+1} - x̂_{t+1} from arrays of measured next states and a ``Prediction``."""
    return np.concatenate(
        (
            measured_pos - pred.pos_ned_m,
            measured_vel - pred.vel_ned_m_s,
            frames.attitude_error_frd(measured_q, pred.q_nb),
            measured_w - pred.omega_frd_rad_s,
        ),
        axis=1,
    )


def residual_one(pos, vel, q, w, pred) -> list[float]:
    """Scalar twin of ``residuals_batch`` for one transition (lists of floats in, list out)."""
    return residual_flat((*pos, *vel, *q, *w), pred)


def residual_flat(x: tuple[float, ...], pred) -> list[float]:
    """``residual_one`` with the measured next state given as its ``Sample.flat()`` tuple ``x``
    (position, velocity, q_nb, omega first) and ``pred`` as (pos, vel, q_nb, omega): ``kernel.residual``,
    the streaming detector's form."""
    p1, v1, q1, w1 = pred
    out = np.empty(N_RESIDUALS)
    kernel.residual(np.asarray(x, dtype=float), np.array([*p1, *v1, *q1, *w1], dtype=float), out)
    return out.tolist()


@dataclass(frozen=True)
class DivergenceNorm:
    """How residuals become one divergence value D_t (paper eq. 2).

    Parameters
    ----------
    kind : ``"plain"`` or ``"normalized"`` (see the module docstring).
    scale : per-residual nominal RMS (12,), in the residuals' units; required for
        ``"normalized"``, ignored for ``"plain"``.
    clip_sigma : normalized norm only: a single residual counts at most this many
        nominal RMS (a robust, Huber-like cap, so that one isolated estimator reset or
        GNSS fusion step cannot dominate a window; a slow attack shifts many residuals
        by moderate amounts and passes through). ``inf`` = no cap.
    """

    kind: str = "normalized"
    scale: tuple[float, ...] | None = None
    clip_sigma: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.kind!r}")
        if not self.clip_sigma > 0:
            raise ValueError(f"clip_sigma must be > 0 (inf = no clipping), got {self.clip_sigma!r}")
        if self.kind == "normalized":
            if self.scale is None:
                raise NotCalibratedError("the normalized divergence needs residual scales from calibration")
            s = np.asarray(self.scale, dtype=float)
            if s.shape != (N_RESIDUALS,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
                raise ValueError(f"scale must be {N_RESIDUALS} positive finite values, got {self.scale!r}")

    @property
    def weights(self) -> NDArray[np.float64]:
        """Per-residual weights w_i with D^2 = sum_i w_i r_i^2."""
        if self.kind == "plain":
            return np.ones(N_RESIDUALS)
        s = np.asarray(self.scale, dtype=float)
        return 1.0 / (s * s * N_RESIDUALS)

    @property
    def square_cap(self) -> float:
        """Cap on one residual's weighted square: a residual counts at most ``clip_sigma``
        nominal RMS (normalized norm only; inf = no cap)."""
        if self.kind != "normalized" or math.isinf(self.clip_sigma):
            return math.inf
        return self.clip_sigma**2 / N_RESIDUALS

    def group_squares(self, residuals: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 4) weighted squared residuals summed per group (position, velocity, attitude, rate)."""
        sq = residuals * residuals * self.weights
        if self.square_cap != math.inf:
            np.minimum(sq, self.square_cap, out=sq)
        out = np.empty((sq.shape[0], len(GROUPS)))
        for col, g in enumerate(GROUPS.values()):
            # (a + b) + c per row, as ``sum(axis=1)`` adds three values, without its per-row cost
            np.add(sq[:, g.start], sq[:, g.start + 1], out=out[:, col])
            out[:, col] += sq[:, g.start + 2]
        return out


class RollingMean:
    """Mean of the last ``k`` values, O(1) per ``update`` (paper eq. 3).

    ``value`` is NaN until ``k`` values arrived since the last ``reset()``.  The running
    sum is recomputed exactly from the buffer every ``k`` updates so rounding does
    not accumulate over long flights.  The arithmetic is ``kernel.window_push``, the
    detector's own window.
    """

    def __init__(self, k: int, width: int = 1) -> None:
        if int(k) < 1:
            raise ValueError(f"window must hold at least 1 value, got {k}")
        self.k = int(k)
        self.width = int(width)
        self._buf = np.zeros((self.k, self.width))
        self._sums = np.zeros(self.width + 1)  # the kernel's layout: one slot past the window's columns
        self._counters = np.zeros(3, dtype=np.int64)
        self._scratch = np.zeros(2 * self.width + self.k + 1)
        self.reset()

    def reset(self) -> None:
        """Empty the window."""
        kernel.window_reset(self._sums, self._counters)

    def update(self, values) -> None:
        """Push one value (a float, or a sequence of ``width`` floats)."""
        row = np.asarray(values if self.width > 1 else (values,), dtype=float).reshape(-1)
        if row.shape != (self.width,):
            raise ValueError(f"expected {self.width} values, got {row.shape[0]}")
        kernel.window_push(self._buf, self._sums, self._counters, row, self.width, self._scratch)

    @property
    def count(self) -> int:
        """Values currently in the window."""
        return int(self._counters[kernel.S_N])

    @property
    def full(self) -> bool:
        """True once ``k`` values are in the window."""
        return self.count == self.k

    @property
    def value(self) -> float:
        """Mean of the window (first component), NaN until full."""
        return float(self._sums[0]) / self.k if self.full else float("nan")

    @property
    def sums(self) -> list[float]:
        """Running sum of each component over the values in the window (k of them once full)."""
        return self._sums[:self.width].tolist()

    @property
    def values(self) -> list[float]:
        """Mean of each component, NaN until full."""
        if not self.full:
            return [float("nan")] * self.width
        return [v / self.k for v in self.sums]


def rolling_mean_segments(values: NDArray[np.float64], valid: NDArray[np.bool_], segment: NDArray[np.int64], k: int,
                          overwrite_values: bool = False) -> NDArray[np.float64]:
    """Batch twin of ``RollingMean``: mean of the last ``k`` valid values within each segment.

    ``values`` (N,) or (N, m); entries where ``valid`` is false are not pushed (the
    output there is NaN). A new segment empties the window.  ``overwrite_values``: the
    caller's array may be used as scratch (saves a copy).  Column-major (Fortran-ordered)
    ``values`` are summed fastest, and the result has the same memory order.
    """
    v = np.asarray(values, dtype=np.float64)
    squeeze = v.ndim == 1
    if squeeze:
        v = v[:, None]
    n, m = v.shape
    valid = np.asarray(valid, dtype=bool)
    seg = np.asarray(segment)
    invalid = np.flatnonzero(~valid)
    # Window sums are differences of one running sum over the flight's valid values
    # (csum[j + 1] - csum[j + 1 - k] for the window ending at valid value j).  When every
    # invalid sample opens a segment (the detector's case: an invalid transition restarts
    # the window) the running sum is taken in place, invalid samples adding 0.0 (which
    # changes no sum), instead of over a compacted copy.
    in_place = not invalid.size or bool(np.all((invalid == 0) | (seg[invalid] != seg[np.maximum(invalid - 1, 0)])))
    if in_place:
        vals = v
        if invalid.size:
            vals = v if overwrite_values else v.copy(order="A")
            vals[invalid] = 0.0
        first = np.ones(n, dtype=bool)  # first valid value of its segment
        first[1:] = (seg[1:] != seg[:-1]) | ~valid[:-1]
        first &= valid
    else:
        idx = np.flatnonzero(valid)
        vals = v[idx]
        sv = seg[idx]
        first = np.ones(idx.size, dtype=bool)
        first[1:] = sv[1:] != sv[:-1]
    n_rows = vals.shape[0]
    order = "F" if (m > 1 and vals.flags.f_contiguous) else "C"
    res = np.empty((n_rows, m), order=order)
    if n_rows >= k:
        csum = np.empty((n_rows + 1, m), order=order)
        csum[0] = 0.0
        np.cumsum(vals, axis=0, out=csum[1:])
        np.subtract(csum[k:], csum[:-k], out=res[k - 1:])
        res[k - 1:] /= k
    res[:k - 1] = np.nan
    # the first k - 1 values of every segment have no full window
    starts = np.flatnonzero(first)
    if starts.size:
        filling = np.zeros(n_rows + 1, dtype=np.int64)
        np.add.at(filling, starts, 1)
        np.add.at(filling, np.minimum(starts + (k - 1), n_rows), -1)
        res[np.cumsum(filling[:-1]) > 0] = np.nan
    if in_place:
        res[invalid] = np.nan
        out = res
    else:
        out = np.full(v.shape, np.nan)
        out[idx] = res
    return out[:, 0] if squeeze else out


@dataclass
class Threshold:
    """T = mu_SD + alpha * sigma_SD learned from nominal SD values (paper eq. 4).

    ``fit(sd)`` sets ``mu_``, ``sigma_``, ``n_``; ``value`` is the threshold.
    """

    alpha: float = 2.5

    def fit(self, sd_nominal: NDArray[np.float64]) -> "Threshold":
        """Learn mu and sigma from nominal SD values (NaNs are ignored)."""
        sd = np.asarray(sd_nominal, dtype=float)
        sd = sd[np.isfinite(sd)]
        if sd.size < 2:
            raise NotCalibratedError("need at least 2 nominal stability-drift values to learn a threshold")
        self.mu_ = float(sd.mean())
        self.sigma_ = float(sd.std(ddof=1))
        self.n_ = int(sd.size)
        return self

    @property
    def value(self) -> float:
        """The threshold T (same unit as SD)."""
        if not hasattr(self, "mu_"):
            raise NotCalibratedError("Threshold used before fit()")
        return threshold_value(self.mu_, self.sigma_, self.alpha)


def threshold_value(mu_sd: float, sigma_sd: float, alpha: float) -> float:
    """T = mu + alpha sigma (eq. 4)."""
    return float(mu_sd + alpha * sigma_sd)


class WarningRule:
    """Turns the SD_t series into warning events (paper eq. 5 plus persistence and re-arm).

    Parameters
    ----------
    threshold : T.
    min_duration_s : SD must stay above T this long before the event fires (s); 0 =
        fire on the first sample above T, as the paper writes it.
    rearm_s : after an event, SD must stay at or below T this long before another
        event can fire (s), so one crossing gives one event.

    ``update(t_s, sd)`` returns the crossing start time (s) when an event fires now,
    else None.  NaN SD (window not full) counts as "not above".  ``t_s`` is the clock
    the durations are measured on (the vehicle clock in the detector, so that a replay
    at any speed decides alike); ``t_tag`` is what is returned as the crossing start
    (default ``t_s``; the detector passes the source-clock time of the sample).
    """

    def __init__(self, threshold: float, min_duration_s: float = 0.5, rearm_s: float = 2.0) -> None:
        self.threshold = float(threshold)
        self.min_duration_s = float(min_duration_s)
        self.rearm_s = float(rearm_s)
        self.reset()

    def reset(self) -> None:
        """Forget any ongoing crossing; re-arm."""
        self.armed = True
        self.in_warning = False
        self._above_since: float | None = None
        self._above_since_tag: float | None = None
        self._below_since: float | None = None
        self._last_t = math.inf
        self._clock_offset = 0.0  # what the clock's backward steps took away (``elapsed_clock``)

    def update(self, t_s: float, sd: float, t_tag: float | None = None) -> float | None:
        """Feed one SD value at time ``t_s``; the crossing start (its ``t_tag``) when an event fires."""
        t_tag = t_s if t_tag is None else t_tag
        if t_s < self._last_t < math.inf:
            self._clock_offset += self._last_t - t_s
        self._last_t = t_s
        t_s += self._clock_offset
        if sd > self.threshold:
            self._below_since = None
            if self._above_since is None:
                self._above_since = t_s
                self._above_since_tag = t_tag
            if self.armed and t_s - self._above_since >= self.min_duration_s:
                self.armed = False
                self.in_warning = True
                return self._above_since_tag
            return None
        self._above_since = None
        self.in_warning = False
        if not self.armed:
            if self._below_since is None:
                self._below_since = t_s
            if t_s - self._below_since >= self.rearm_s:
                self.armed = True
        return None


def elapsed_clock(t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """``t_s`` with every backward step counted as no time: the clock the rules' durations are
    measured on. A reboot sets the vehicle clock back; without this a re-arm time that began
    before it would never end (the new clock is far behind), and the stream and batch faces
    would part."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2 or not (t[1:] < t[:-1]).any():
        return t
    return t[0] + np.concatenate(([0.0], np.cumsum(np.maximum(np.diff(t), 0.0))))


def warning_events_batch(t_s: NDArray[np.float64], sd: NDArray[np.float64], threshold: float, min_duration_s: float, rearm_s: float) -> list[tuple[int, int]]:
    """Batch twin of ``WarningRule``: (fire index, crossing start index) of every event."""
    return condition_events(t_s, np.asarray(sd) > threshold, min_duration_s, rearm_s)


def condition_events(t_s: NDArray[np.float64], above: NDArray[np.bool_], min_duration_s: float, rearm_s: float) -> list[tuple[int, int]]:
    """(fire index, start index) of the events of the warning rule on any alarm condition.

    Works run by run (stretches above / not above) rather than sample by sample, so
    its cost grows with the number of crossings, not the number of samples.  Shared by
    the detector and the baseline detectors of the evaluation, so that all use the
    same persistence and re-arm rule.
    """
    above = np.asarray(above, dtype=bool)
    t_s = elapsed_clock(t_s)
    n = above.size
    if n == 0:
        return []
    change = np.flatnonzero(above[1:] != above[:-1]) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, n]  # exclusive
    events: list[tuple[int, int]] = []
    armed = True
    for s, e in zip(starts.tolist(), ends.tolist()):
        if above[s]:
            if armed:
                j = s + int(np.searchsorted(t_s[s:e] - t_s[s], min_duration_s, side="left"))
                if j < e:
                    events.append((j, s))
                    armed = False
        elif not armed:
            if t_s[e - 1] - t_s[s] >= rearm_s:
                armed = True
    return events


def nearest_test(test: str, value: float, level: float, excess: float = math.nan,
                 excess_limit: float = math.inf) -> tuple[str, float, float, float]:
    """The test nearest to firing: ``(test, value, level, value / level)``.

    ``test``/``value``/``level`` are the main test (``"cusum"``: S and h in sigma * s, or
    ``"threshold"``: SD and T); ``excess``/``excess_limit`` the default rule's limit on the
    uncapped drift excess (sigma; inf = none). The limit is named when its ratio is the larger,
    or when the main test's level is unknown (<= 0 or NaN). The ratio is >= 1 where a warning
    condition holds, NaN where neither level is known. One rule for the live detector
    (``Detector.deciding``) and for a fired warning (``WarningEvent.alarm_ratio``).
    """
    ratio = value / level if level > 0 else math.nan
    if 0.0 < excess_limit < math.inf:
        excess_ratio = excess / excess_limit
        if excess_ratio > ratio or (ratio != ratio and excess_ratio == excess_ratio):
            return "limit", excess, excess_limit, excess_ratio
    return test, value, level, ratio


def leading_index(z, deciding) -> int | None:
    """Index of the deciding group with the largest finite z-score (None when none is finite).

    ``z``: the groups' z-scores (sigma); ``deciding``: the indices of the groups that may decide
    (report-only groups left out). The group a warning names and a status row shows, in both
    the streaming and the batch face.
    """
    best, best_z = None, -math.inf
    for j in deciding:
        zj = float(z[j])
        if zj == zj and (best is None or zj > best_z):
            best, best_z = j, zj
    return best


def _crossed(name: str, value: float, level_name: str, level: float, unit: str) -> str:
    """``"CUSUM 31.9 > h 16.3 σ·s"``; at 3 significant digits a value that has just crossed its level
    often prints as the level itself, so then it says ``"CUSUM reached h 2422 σ·s"``."""
    unit = f" {unit}" if unit else ""
    v, lv = f"{value:.3g}", f"{level:.3g}"
    if v == lv:
        return f"{name} reached {level_name} {level:.4g}{unit}"
    return f"{name} {v} > {level_name} {lv}{unit}"


@dataclass(frozen=True)
class WarningEvent:
    """One early warning: SD_t crossed T and stayed above it for the minimum duration.

    Attributes
    ----------
    t_s : when the warning was raised (s, the source clock: since the first message).
    t_boot_s : the same instant on the vehicle clock (s since boot), NaN if unknown.
    t_cross_s : when SD first went above T in this crossing (s, source clock).
    sd, threshold : SD_t at the warning and T (divergence units).
    dominant : the residual group with the largest share of the windowed divergence.
    domain : ``"translational"`` or ``"rotational"`` (the dominant group's).
    contributions : paper rule: share of each group in the windowed squared divergence
        (sums to 1); default rule: each group's z-score at the warning.
    segment : the telemetry segment it happened in.
    group : the group that carried the evidence (same as ``dominant``).
    rule : ``"default"`` or ``"paper"``.
    statistic, limit : the decision statistic at the warning and its alarm level
        (CUSUM S and h, or SD and T).
    regime_unseen : regime features beyond what calibration saw (``regime.FEATURES``);
        empty when the flight regime was covered by the calibration flights.
    trigger : which test fired: ``"threshold"`` (paper rule, SD > T), ``"cusum"`` (default
        rule, S > h) or ``"limit"`` (default rule, the excess held above its limit).
    excess, excess_limit : default rule: the uncapped drift excess Z_t at the warning and
        its limit (sigma-equivalents; inf = no limit); NaN for the paper rule.
    """

    t_s: float
    t_boot_s: float
    t_cross_s: float
    sd: float
    threshold: float
    dominant: str
    domain: str
    contributions: dict[str, float] = field(default_factory=dict)
    segment: int = 0
    group: str = ""
    rule: str = "paper"
    statistic: float = float("nan")
    limit: float = float("nan")
    regime_unseen: tuple[str, ...] = ()
    trigger: str = ""
    excess: float = float("nan")
    excess_limit: float = float("nan")

    @property
    def alarm_ratio(self) -> float:
        """The test that fired, as a ratio to its level (>= 1 at a warning): SD/T under the paper
        rule; the larger of S/h and the excess over its limit under the default rule (what
        ``Detector.alarm_ratio`` says of the live detector). NaN when the levels are unknown."""
        if self.rule == "default":
            return nearest_test("cusum", self.statistic, self.limit, self.excess, self.excess_limit)[3]
        return nearest_test("threshold", self.sd, self.threshold)[3]

    def decision_text(self) -> str:
        """What decided the warning, in one phrase with its numbers, e.g. ``CUSUM 31.9 > h 16.3 σ·s``
        (default rule), ``excess 25.0 > limit 23.7 σ`` or ``SD 0.0712 > T 0.0650`` (paper rule)."""
        if self.trigger == "limit":
            return _crossed("excess", self.excess, "limit", self.excess_limit, "σ")
        if self.trigger == "cusum" or (self.rule == "default" and self.trigger != "threshold"):
            return _crossed("CUSUM", self.statistic, "h", self.limit, "σ·s")
        return _crossed("SD", self.sd, "T", self.threshold, "")

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN times become None)."""
        def clean(x: float):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

        return {
            "t_s": clean(self.t_s),
            "t_boot_s": clean(self.t_boot_s),
            "t_cross_s": clean(self.t_cross_s),
            "sd": self.sd,
            "threshold": self.threshold,
            "dominant": self.dominant,
            "domain": self.domain,
            "contributions": {k: round(v, 6) for k, v in self.contributions.items()},
            "segment": self.segment,
            "group": self.group or self.dominant,
            "rule": self.rule,
            "statistic": clean(self.statistic),
            "limit": clean(self.limit),
            "regime_unseen": list(self.regime_unseen),
            "trigger": self.trigger,
            "excess": clean(self.excess),
            "excess_limit": clean(self.excess_limit),
            "alarm_ratio": clean(self.alarm_ratio),
            "decision": self.decision_text(),
        }


def group_shares(group_sd: np.ndarray) -> np.ndarray:
    """Per-sample share of each state-residual group in the windowed divergence: (N, 4) windowed
    group squares -> (N, 4) shares, rows summing to 1; NaN where the total is zero or undefined."""
    g = np.asarray(group_sd, dtype=float)
    total = g.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, g / total, np.nan)


def contributions_from_group_means(group_means) -> dict[str, float]:
    """Normalize windowed per-group squares into shares that sum to 1."""
    total = float(sum(group_means))
    if not total > 0:
        return {g: 0.0 for g in GROUP_NAMES}
    return {g: float(v) / total for g, v in zip(GROUP_NAMES, group_means)}
