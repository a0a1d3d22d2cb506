"""Scoring of early-warning detectors: pure functions, ``nan`` when undefined.

Every metric of the evaluation is computed here from plain arrays, so the same
definitions apply to the built-in simulator and to recorded PX4 flights
(``docs/evaluation.md`` gives them in words):

* **detection delay** = t_alarm - t_onset, with t_alarm the first time at or after
  the attack onset at which the detector is in alarm;
* **visible instability** = first time at or after the onset at which a ground-truth
  signal (tracking error, tilt oscillation) exceeds a level, optionally for a
  sustained time (see ``InstabilityDefinition``);
* **lead time** = t_instability - t_alarm (positive: the warning came first);
* **position error at the warning** = true tracking error at t_alarm;
* **false warnings** = alarm onsets (rising edges) in healthy flight, per run and per
  flight hour; **detection rate** = detected attack runs / attack runs.

No function raises on "nothing happened": it returns ``nan`` (or an empty array).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import poisson

from ..drift import condition_events

Array = NDArray[np.float64]

__all__ = [
    "InstabilityDefinition",
    "DEFAULT_INSTABILITY",
    "alarm_onsets",
    "warning_fire_times",
    "alarm_time_after",
    "first_time_true",
    "first_crossing_time",
    "instability_time",
    "rolling_std",
    "detection_delay",
    "lead_time",
    "value_at",
    "false_alarm_rate_per_hour",
    "detection_rate",
    "nan_stats",
]


def alarm_onsets(t_s: ArrayLike, alarm: ArrayLike) -> Array:
    """Times (s) at which an alarm state switches on (rising edges; a run starting in alarm counts once).

    Parameters
    ----------
    t_s : array (N,)
        Sample times (s).
    alarm : array of bool (N,)
        Alarm state per sample.
    """
    t = np.asarray(t_s, dtype=float)
    a = np.asarray(alarm, dtype=bool)
    if a.size == 0:
        return np.zeros(0)
    rise = a & ~np.concatenate(([False], a[:-1]))
    return t[rise]


def warning_fire_times(
    t_s: ArrayLike, above: ArrayLike, min_duration_s: float = 0.5, rearm_s: float = 2.0
) -> Array:
    """Times (s) at which warnings fire under the detector's persistence/re-arm rule (paper eq. 5).

    A warning fires once the alarm condition has held for ``min_duration_s``; the next
    one can only fire after the condition was off for ``rearm_s``. The same rule is
    applied to every detector so that false-warning counts compare alike.

    Parameters
    ----------
    t_s : array (N,)
        Sample times (s), increasing.
    above : array of bool (N,)
        Alarm condition per sample (statistic above its threshold).
    min_duration_s : float
        Persistence before firing (s); 0 = first sample above.
    rearm_s : float
        Time below before re-arming (s).
    """
    t = np.asarray(t_s, dtype=float)
    fires = [t[j] for j, _ in condition_events(t, np.asarray(above, dtype=bool), min_duration_s, rearm_s)]
    return np.asarray(fires, dtype=float)


def alarm_time_after(t_s: ArrayLike, above: ArrayLike, fire_times_s: ArrayLike, onset_s: float) -> float:
    """Time (s) the detector is first *warning* at or after ``onset_s``; ``nan`` if never.

    That is the first warning fired at or after the onset, or the first sample after the
    onset when a warning fired before the onset is still standing then (the alarm
    condition held continuously since it fired).
    """
    t = np.asarray(t_s, dtype=float)
    a = np.asarray(above, dtype=bool)
    f = np.asarray(fire_times_s, dtype=float)
    after = f[f >= onset_s]
    best = float(after.min()) if after.size else float("nan")
    idx = np.flatnonzero(t >= onset_s)
    if idx.size and a[idx[0]]:
        i0 = idx[0]
        below = np.flatnonzero(~a[: i0 + 1])
        stretch_start = t[below[-1] + 1] if below.size else t[0]
        if np.any((f >= stretch_start) & (f < onset_s)):
            return float(t[i0])
    return best


def first_time_true(t_s: ArrayLike, mask: ArrayLike, after_s: float = -np.inf) -> float:
    """First time (s) at or after ``after_s`` where ``mask`` is true; ``nan`` if never."""
    t = np.asarray(t_s, dtype=float)
    m = np.asarray(mask, dtype=bool) & (t >= after_s)
    idx = np.flatnonzero(m)
    return float(t[idx[0]]) if idx.size else float("nan")


def first_crossing_time(
    t_s: ArrayLike,
    signal: ArrayLike,
    level: float,
    after_s: float = -np.inf,
    sustain_s: float = 0.0,
) -> float:
    """First time (s) at or after ``after_s`` at which ``signal > level`` and stays so for ``sustain_s``.

    Parameters
    ----------
    t_s : array (N,)
        Sample times (s), increasing.
    signal : array (N,)
        Signal in the unit of ``level``; NaN samples count as "not above".
    level : float
        Level to exceed (same unit as ``signal``).
    after_s : float
        Only crossings at or after this time count (s), e.g. the attack onset.
    sustain_s : float
        Minimum duration the signal must stay above ``level`` (s); 0 = first sample above.

    Returns
    -------
    float
        Start time of the first qualifying stretch (s), ``nan`` if none.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(signal, dtype=float)
    above = np.zeros(x.shape, dtype=bool)
    np.greater(x, level, out=above, where=np.isfinite(x))
    above &= t >= after_s
    if not above.any():
        return float("nan")
    if sustain_s <= 0.0:
        return float(t[np.flatnonzero(above)[0]])
    # Stretches of consecutive "above" samples: start/end indices.
    edges = np.diff(np.concatenate(([0], above.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    for s, e in zip(starts, ends):
        # A stretch still open at the end of the record only counts if long enough.
        if t[e] - t[s] >= sustain_s:
            return float(t[s])
    return float("nan")


def rolling_std(t_s: ArrayLike, signal: ArrayLike, window_s: float) -> Array:
    """Trailing standard deviation of ``signal`` over the last ``window_s`` seconds (NaN until full).

    Used for "attitude oscillation": the spread of the true tilt in a short window.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(signal, dtype=float)
    out = np.full(x.shape, np.nan)
    if x.size == 0:
        return out
    c1 = np.concatenate(([0.0], np.cumsum(x)))
    c2 = np.concatenate(([0.0], np.cumsum(x * x)))
    start = np.searchsorted(t, t - window_s, side="left")
    n = np.arange(1, x.size + 1) - start
    full = (t - t[0]) >= window_s
    s1 = c1[1:] - c1[start]
    s2 = c2[1:] - c2[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    out[full & (n > 1)] = np.sqrt(var[full & (n > 1)])
    return out


@dataclass(frozen=True)
class InstabilityDefinition:
    """When an attack has become *visible*: a ground-truth signal above a level after onset.

    Parameters
    ----------
    name : str
        Short identifier used in reports (e.g. ``"track_0.5m"``).
    signal : {"tracking_error_m", "tilt_osc_rad"}
        ``tracking_error_m``: true 3D distance to the reference position (m);
        ``tilt_osc_rad``: trailing standard deviation of the true tilt angle (rad) over
        ``window_s`` (attitude oscillation).
    level : float
        Level in the signal's unit (m or rad).
    sustain_s : float
        The signal must stay above the level this long (s); 0 = first sample.
    window_s : float
        Window of the tilt-oscillation standard deviation (s).
    """

    name: str
    signal: str
    level: float
    sustain_s: float = 0.0
    window_s: float = 1.0

    def __post_init__(self) -> None:
        if self.signal not in ("tracking_error_m", "tilt_osc_rad"):
            raise ValueError(f"unknown instability signal {self.signal!r} (tracking_error_m or tilt_osc_rad)")
        if not np.isfinite(self.level):
            raise ValueError("instability level must be finite")


DEFAULT_INSTABILITY: tuple[InstabilityDefinition, ...] = (
    InstabilityDefinition("track_0.5m", "tracking_error_m", 0.5),
    InstabilityDefinition("track_1.0m", "tracking_error_m", 1.0),
    InstabilityDefinition("tilt_osc_3deg", "tilt_osc_rad", float(np.deg2rad(3.0)), sustain_s=0.5, window_s=1.0),
)
"""Default definitions; the first one is the primary (used for the paper comparison)."""


def instability_time(
    definition: InstabilityDefinition,
    t_s: ArrayLike,
    onset_s: float,
    tracking_error_m: ArrayLike | None = None,
    tilt_rad: ArrayLike | None = None,
) -> float:
    """Time of visible instability (s) under ``definition``, ``nan`` if never or signal missing."""
    if definition.signal == "tracking_error_m":
        if tracking_error_m is None:
            return float("nan")
        sig = np.asarray(tracking_error_m, dtype=float)
    else:
        if tilt_rad is None:
            return float("nan")
        sig = rolling_std(t_s, tilt_rad, definition.window_s)
    return first_crossing_time(t_s, sig, definition.level, after_s=onset_s, sustain_s=definition.sustain_s)


def detection_delay(t_alarm_s: float, onset_s: float) -> float:
    """t_alarm - t_onset (s); ``nan`` if either is undefined."""
    return float(t_alarm_s - onset_s) if np.isfinite(t_alarm_s) and np.isfinite(onset_s) else float("nan")


def lead_time(t_instability_s: float, t_alarm_s: float) -> float:
    """t_instability - t_alarm (s): positive when the alarm came first; ``nan`` if either is undefined."""
    if np.isfinite(t_instability_s) and np.isfinite(t_alarm_s):
        return float(t_instability_s - t_alarm_s)
    return float("nan")


def value_at(t_s: ArrayLike, signal: ArrayLike, t_query_s: float) -> float:
    """``signal`` linearly interpolated at ``t_query_s`` (s); ``nan`` outside the record or if undefined."""
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(signal, dtype=float)
    if not np.isfinite(t_query_s) or t.size == 0 or t_query_s < t[0] or t_query_s > t[-1]:
        return float("nan")
    return float(np.interp(t_query_s, t, x))


def warned_first(t_alarm_s: float, others_t_alarm_s: Sequence[float]) -> bool:
    """Whether a warning at ``t_alarm_s`` came strictly before every other detector's (s).

    A detector that never warned (``nan``) is beaten by any warning; a run the first one did not
    warn in is never won; a tie is not a win.
    """
    if not np.isfinite(t_alarm_s):
        return False
    return all(not np.isfinite(o) or t_alarm_s < o for o in others_t_alarm_s)


def false_alarm_rate_per_hour(n_alarms: int, flight_time_s: float) -> float:
    """False alarms per flight hour; ``nan`` with no flight time."""
    return float(n_alarms) / (flight_time_s / 3600.0) if flight_time_s > 0 else float("nan")


def poisson_at_least(n: int, expected: float) -> float:
    """P(N >= n) for N ~ Poisson(``expected``): how likely ``n`` or more false warnings are when the
    calibration's promised rate holds (1 for n <= 0; NaN for an unknown expectation)."""
    if n <= 0:
        return 1.0
    if not (expected >= 0 and math.isfinite(expected)):
        return float("nan")
    return float(poisson.sf(n - 1, expected))


def detection_rate(detected: Sequence[bool]) -> float:
    """Fraction of attack runs detected; ``nan`` with no runs."""
    d = np.asarray(list(detected), dtype=bool)
    return float(d.mean()) if d.size else float("nan")


@dataclass(frozen=True)
class NanStats:
    """Summary of the finite values of a sample (``n`` counts them; the rest are ``nan`` if ``n == 0``)."""

    n: int
    mean: float
    std: float
    min: float
    max: float
    median: float

    def to_dict(self) -> dict[str, float | int]:
        return {"n": self.n, "mean": self.mean, "std": self.std, "min": self.min, "max": self.max, "median": self.median}


def nan_stats(values: ArrayLike) -> NanStats:
    """Mean, std (population), min, max, median of the finite entries of ``values``."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        nan = float("nan")
        return NanStats(0, nan, nan, nan, nan, nan)
    return NanStats(int(v.size), float(v.mean()), float(v.std()), float(v.min()), float(v.max()), float(np.median(v)))
