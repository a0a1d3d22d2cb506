"""The stability-drift detector: model + divergence + window + threshold + warning rule.

``StabilityDriftDetector(profile)`` is fed one aligned ``Sample`` per control cycle
(``update``) and reads out ``divergence``, ``sd``, ``threshold``, ``in_warning``; or it
processes a whole flight at once (``run``), with the same numbers.  Per cycle:

1. predict x̂_t from (x_{t-1}, u_{t-1}) over the measured interval (eq. 1),
2. D_t = ||x_t - x̂_t|| in the profile's norm (eq. 2),
3. SD_t = mean of the last k divergences of the gap-free segment (eq. 3),
4. warn when SD_t > T = mu + alpha sigma (eqs. 4-5) for ``min_duration_s``.

Every duration that decides a warning (persistence, re-arm, gaps) is measured on the
vehicle clock (``t_boot_s``; ``t_s`` only where the source has no vehicle clock), so a
replay at any speed and a live run give the same events; event times are reported
on both clocks.

A new telemetry segment, or an interval longer than ``profile.max_gap_s``, restarts
the window: a gap is never bridged.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .drift import (
    DOMAIN,
    GROUP_NAMES,
    RollingMean,
    WarningEvent,
    WarningRule,
    contributions_from_group_means,
    residual_one,
    residuals_batch,
    rolling_mean_segments,
    warning_events_batch,
)
from .errors import SampleError
from .model import QuadrotorModel, resolve_rate_model
from .profile import VehicleProfile
from .samples import Sample, SampleArrays, nominal_interval_s

BATCH_CHUNK = 16384
"""Samples per chunk of the batch path."""
RATE_CHECK_INTERVALS = 50
"""Streaming: intervals collected before the stream's rate is checked against the profile."""


@dataclass
class DriftResult:
    """Stability drift over a whole flight (batch path); arrays have one entry per sample.

    Attributes
    ----------
    t_s, t_boot_s : sample times (source clock; vehicle clock or NaN) (s).
    divergence : D_t, NaN where no valid transition ends at the sample.
    sd : SD_t, NaN until the window is full.
    residuals : (N, 12) x_t - x̂_t (see ``drift.RESIDUAL_NAMES``), NaN where invalid.
    group_sd : (N, 4) windowed weighted squared residuals per group (position, velocity,
        attitude, rate); they sum to SD^2-like contributions and say what diverged.
    above : SD_t > T.
    threshold : T.
    warnings : the warning events.
    segment : effective segment ids (gaps longer than the profile's limit split them).
    """

    t_s: NDArray[np.float64]
    t_boot_s: NDArray[np.float64]
    divergence: NDArray[np.float64]
    sd: NDArray[np.float64]
    residuals: NDArray[np.float64]
    group_sd: NDArray[np.float64]
    above: NDArray[np.bool_]
    threshold: float
    warnings: list[WarningEvent] = field(default_factory=list)
    segment: NDArray[np.int64] | None = None

    @property
    def first_warning_t_s(self) -> float:
        """Time of the first warning (s), NaN if none."""
        return self.warnings[0].t_s if self.warnings else float("nan")

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series: t_s, t_boot_s, divergence, sd, threshold, above, per-group shares."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        total = self.group_sd.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(total > 0, self.group_sd / total, np.nan)
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "t_boot_s", "divergence", "sd", "threshold", "above"] + [f"share_{g}" for g in GROUP_NAMES])
            for i in range(len(self.t_s)):
                w.writerow(
                    [f"{self.t_s[i]:.6f}", _fmt(self.t_boot_s[i]), _fmt(self.divergence[i]), _fmt(self.sd[i]),
                     f"{self.threshold:.6g}", int(self.above[i])] + [_fmt(v) for v in share[i]]
                )
        return p


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.6g}"


class StabilityDriftDetector:
    """Streaming and batch stability-drift early warning (see the module docstring).

    Parameters
    ----------
    profile : a calibrated ``VehicleProfile``.
    vehicle_type : MAV_TYPE or frame name of the stream, checked against the profile.
    check_rate : raise ``ProfileMismatchError`` when the stream's state rate does not fit
        the profile (checked after ``RATE_CHECK_INTERVALS`` intervals when streaming).
    """

    def __init__(self, profile: VehicleProfile, vehicle_type: int | str | None = None, check_rate: bool = True) -> None:
        if not isinstance(profile, VehicleProfile):
            raise TypeError(f"StabilityDriftDetector needs a VehicleProfile, got {type(profile).__name__}")
        profile.check_stream(vehicle_type=vehicle_type)
        self.profile = profile
        self.check_rate = check_rate
        self.model = QuadrotorModel(profile.model)
        norm = profile.divergence_norm()
        self._weights = norm.weights.tolist()
        self._cap = norm.square_cap
        self._norm = norm
        self._max_gap_s = float(profile.max_gap_s)
        self._k = int(profile.window_samples)
        self.reset()

    # -- streaming ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all history (window, warning state, counters)."""
        self._window = RollingMean(self._k, width=1 + len(GROUP_NAMES))
        self._rule = WarningRule(self.profile.threshold, self.profile.min_duration_s, self.profile.rearm_s)
        self._prev: Sample | None = None
        self._prev_clock = float("nan")
        self._rate_model = None if self.profile.model.rate_model == "auto" else self.profile.model.rate_model
        self._intervals: list[float] = []
        self._rate_checked = not self.check_rate
        self.divergence = float("nan")
        self.residual: list[float] | None = None
        self.warnings: list[WarningEvent] = []
        self.n_samples = 0
        self.n_transitions = 0
        self.n_gaps = 0

    @property
    def threshold(self) -> float:
        """T (divergence units)."""
        return self._rule.threshold

    @property
    def sd(self) -> float:
        """Current SD_t (NaN until the window is full)."""
        return self._window.value

    @property
    def in_warning(self) -> bool:
        """True from a warning until SD falls back to or below T."""
        return self._rule.in_warning

    @property
    def window_fill(self) -> float:
        """Fraction of the window filled since the last segment start (0..1)."""
        return self._window.count / self._k

    def contributions(self) -> dict[str, float]:
        """Share of each residual group in the current window."""
        return contributions_from_group_means(self._window.values[1:])

    def update(self, sample: Sample) -> WarningEvent | None:
        """Feed the next aligned sample; returns a ``WarningEvent`` when a warning fires now."""
        pos = sample.pos_ned_m.tolist()
        vel = sample.vel_ned_m_s.tolist()
        q = sample.q_nb.tolist()
        w = sample.omega_frd_rad_s.tolist()
        if len(pos) != 3 or len(vel) != 3 or len(q) != 4 or len(w) != 3:
            raise SampleError("sample state vectors must have 3, 3, 4 and 3 components")
        # one sum instead of 16 checks: NaN and inf propagate through it
        if not math.isfinite(sum((*pos, *vel, *q, *w, sample.thrust, sample.t_s))):
            raise SampleError(f"sample at t_s={sample.t_s!r} has non-finite state, thrust or time")
        clock = sample.t_boot_s if math.isfinite(sample.t_boot_s) else sample.t_s
        prev = self._prev
        self.n_samples += 1
        self.divergence = float("nan")
        self.residual = None
        if prev is None or sample.segment != prev.segment:
            self._window.reset()
        else:
            dt = clock - self._prev_clock
            if not dt > 0:
                raise SampleError(f"time does not increase: {self._prev_clock!r} -> {clock!r} s within segment {sample.segment}")
            if dt > self._max_gap_s:
                self.n_gaps += 1
                self._window.reset()
            else:
                self._check_rate(dt)
                if self._rate_model is None:
                    self._rate_model = _rate_model_of(prev)
                dt_rot = sample.att_t_boot_s - prev.att_t_boot_s
                pred = self.model.predict_one(prev, dt, self._rate_model, dt_rot if dt_rot >= 0.0 else None)
                r = residual_one(pos, vel, q, w, pred)
                wt = self._weights
                if self._cap == math.inf:
                    sq = [ri * ri * wi for ri, wi in zip(r, wt)]
                else:
                    cap = self._cap
                    sq = [min(ri * ri * wi, cap) for ri, wi in zip(r, wt)]
                groups = (sq[0] + sq[1] + sq[2], sq[3] + sq[4] + sq[5], sq[6] + sq[7] + sq[8], sq[9] + sq[10] + sq[11])
                d = math.sqrt(groups[0] + groups[1] + groups[2] + groups[3])
                self._window.update((d, *groups))
                self.divergence = d
                self.residual = r
                self.n_transitions += 1
        self._prev = sample
        self._prev_clock = clock
        values = self._window.values
        start = self._rule.update(clock, values[0], sample.t_s)
        if start is None:
            return None
        event = _make_event(sample.t_s, sample.t_boot_s, start, values[0], self.threshold, values[1:], sample.segment)
        self.warnings.append(event)
        return event

    def _check_rate(self, dt: float) -> None:
        if self._rate_checked:
            return
        self._intervals.append(dt)
        if len(self._intervals) >= RATE_CHECK_INTERVALS:
            self.profile.check_stream(sample_rate_hz=1.0 / nominal_interval_s(self._intervals))
            self._rate_checked = True

    # -- batch ------------------------------------------------------------------------------
    def run(self, samples: SampleArrays) -> DriftResult:
        """Stability drift over a whole flight, with the same numbers as feeding ``update``."""
        samples.validate()
        n = len(samples)
        seg = samples.segment
        dt = samples.dt_s
        same = np.zeros(n, dtype=bool)
        same[1:] = seg[1:] == seg[:-1]
        valid = same & np.isfinite(dt) & (dt > 0) & (dt <= self._max_gap_s)
        # a new segment, or a too long interval, restarts the window
        eff_seg = np.cumsum(~valid)
        if self.check_rate:
            ok_dt = dt[valid]
            if ok_dt.size >= RATE_CHECK_INTERVALS:
                self.profile.check_stream(sample_rate_hz=1.0 / nominal_interval_s(ok_dt[:RATE_CHECK_INTERVALS]))
        model = self.model
        if self.profile.model.rate_model == "auto":
            model = model.with_rate_model(resolve_rate_model(self.profile.model, samples))
        residuals = np.full((n, 12), np.nan)
        groups = np.full((n, len(GROUP_NAMES)), np.nan)
        # Chunks keep the temporaries in cache: ~2x faster than one pass over a long flight.
        for c0 in range(0, n, BATCH_CHUNK):
            c1 = min(n, c0 + BATCH_CHUNK + 1)
            chunk = samples.slice(c0, c1)
            j = np.flatnonzero(valid[c0:c1][1:]) + 1  # transition (j-1) -> j within the chunk
            if not j.size:
                continue
            p = model.predict(chunk.slice(0, c1 - c0 - 1), dt_s=chunk.dt_s[1:], dt_rot_s=chunk.rotation_dt_s()[1:])
            p = _take_prediction(p, j - 1)
            r = residuals_batch(chunk.pos_ned_m[j], chunk.vel_ned_m_s[j], chunk.q_nb[j], chunk.omega_frd_rad_s[j], p)
            residuals[c0 + j] = r
            groups[c0 + j] = self._norm.group_squares(r)
        divergence = np.sqrt(groups.sum(axis=1))
        stacked = rolling_mean_segments(np.column_stack((divergence, groups)), valid, eff_seg, self._k)
        # where no transition ended (segment start), streaming reports the emptied window: NaN too
        sd = stacked[:, 0]
        group_sd = stacked[:, 1:]
        threshold = self.profile.threshold
        events = []
        for fire, start in warning_events_batch(samples.t_boot_clock(), sd, threshold, self.profile.min_duration_s, self.profile.rearm_s):
            events.append(_make_event(samples.t_s[fire], samples.t_boot_s[fire], samples.t_s[start], sd[fire], threshold, group_sd[fire], int(seg[fire])))
        return DriftResult(
            t_s=samples.t_s, t_boot_s=samples.t_boot_s, divergence=divergence, sd=sd, residuals=residuals,
            group_sd=group_sd, above=sd > threshold, threshold=threshold, warnings=events, segment=eff_seg,
        )


def _rate_model_of(sample: Sample) -> str:
    if np.isfinite(sample.rate_sp_frd_rad_s).all():
        return "setpoint"
    if np.isfinite(sample.motors).all():
        return "motors"
    return "hold"


def _take_prediction(pred, idx):
    from .model import Prediction

    return Prediction(pred.pos_ned_m[idx], pred.vel_ned_m_s[idx], pred.q_nb[idx], pred.omega_frd_rad_s[idx])


def _make_event(t_s, t_boot_s, t_cross_s, sd, threshold, group_means, segment) -> WarningEvent:
    contrib = contributions_from_group_means(list(group_means))
    dominant = max(contrib, key=contrib.get)
    return WarningEvent(
        t_s=float(t_s), t_boot_s=float(t_boot_s), t_cross_s=float(t_cross_s), sd=float(sd), threshold=float(threshold),
        dominant=dominant, domain=DOMAIN[dominant], contributions=contrib, segment=int(segment),
    )
