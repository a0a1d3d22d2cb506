"""The stability-drift detector: model + divergence + window + threshold + decision.

``StabilityDriftDetector(profile, rule=...)`` is fed one aligned ``Sample`` per control
cycle (``update``) and reads out ``divergence``, ``sd``, ``threshold``, ``statistic``,
``alarm_ratio``, ``in_warning``; or it processes a whole flight at once (``run``), with
the same numbers.  Two rules:

``"paper"`` — the paper's method as written, per cycle:

1. predict x̂_t from (x_{t-1}, u_{t-1}) over the measured interval (eq. 1),
2. D_t = ||x_t - x̂_t|| in the profile's norm (eq. 2),
3. SD_t = mean of the last k divergences of the gap-free segment (eq. 3),
4. warn when SD_t > T = mu + alpha sigma (eqs. 4-5) (``min_duration_s``, default 0).

``"default"`` — specific evidence, combined without dilution, decided sequentially:

1. the state residual of step 2 plus the one-step consistency groups of
   ``consistency`` (specific force, angular rate, kinematics), each normalized by its
   regime-conditioned nominal scale (``regime``);
2. per group the windowed energy and shift statistics as z-scores (``evidence``);
   the drift excess Z_t is the largest of them (one group diverging is enough);
3. a CUSUM of Z_t beyond the allowance alpha on the vehicle clock, warning when it
   exceeds the alarm level h set for a stated false-alarm rate (``sequential``).

The paper rule's SD and T are computed in both modes and always reported beside the
default (``DriftResult.sd``, ``paper_warnings``).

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

from . import consistency, regime, sequential
from .consistency import CORRECTION_SIGMA, GROUP_DIMS, group_residuals, transition_residuals_flat
from .drift import (
    DOMAIN,
    GROUP_NAMES,
    RollingMean,
    WarningEvent,
    WarningRule,
    condition_events,
    contributions_from_group_means,
    residual_flat,
    residuals_batch,
    rolling_mean_segments,
    warning_events_batch,
)
from .errors import NotCalibratedError, SampleError
from .evidence import REPORT_ONLY_GROUPS, SHIFT_GROUPS, EvidenceModel, evidence_batch
from .model import Prediction, QuadrotorModel, resolve_rate_model
from .profile import RULES, VehicleProfile
from .samples import Sample, SampleArrays, nominal_interval_s

BATCH_CHUNK = 16384
"""Samples per chunk of the batch path."""
RATE_CHECK_INTERVALS = 50
"""Streaming: intervals collected before the stream's rate is checked against the profile."""
_PAPER_COLS = 1 + len(GROUP_NAMES)
"""Streaming window: its first columns are D_t and the four state-group squares (the paper rule)."""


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
    warnings : the warning events of ``rule``.
    segment : effective segment ids (gaps longer than the profile's limit split them).
    rule : ``"default"`` or ``"paper"``.
    paper_warnings : the paper rule's events (equal to ``warnings`` in paper mode).
    groups : default rule: the scored groups; paper rule: the four state groups.
    group_excess : default rule: (N, G) per-group z-score (sigma-equivalents; above
        ``kappa`` is beyond the group's nominal mu + alpha sigma); paper rule: None.
    group_threshold : (G,) the per-group level (kappa) of ``group_excess``.
    excess : default rule: (N,) drift excess Z_t (as the CUSUM counts it); None in paper mode.
    raw_excess : default rule: (N,) the same never capped, against ``excess_limit``; None in paper mode.
    excess_limit : the limit on ``raw_excess`` (``sequential``; inf = none).
    alarm : (N,) where a warning condition holds: default rule S > h or the excess held
        above its limit; paper rule SD > T (``above``).
    statistic : (N,) the decision statistic (CUSUM S_t; paper mode: SD_t).
    statistic_limit : its alarm level (h; paper mode: T).
    corrections : (N,) bool, estimator corrections recognised (default rule).
    absent_groups : calibrated groups whose streams this flight lacks.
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
    rule: str = "paper"
    paper_warnings: list[WarningEvent] = field(default_factory=list)
    groups: tuple[str, ...] = GROUP_NAMES
    group_excess: NDArray[np.float64] | None = None
    group_threshold: NDArray[np.float64] | None = None
    excess: NDArray[np.float64] | None = None
    raw_excess: NDArray[np.float64] | None = None
    excess_limit: float = float("inf")
    alarm: NDArray[np.bool_] | None = None
    statistic: NDArray[np.float64] | None = None
    statistic_limit: float = float("nan")
    corrections: NDArray[np.bool_] | None = None
    absent_groups: tuple[str, ...] = ()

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
    rule : ``"default"`` or ``"paper"``; None = the profile's ``rule``.  The default rule
        needs a profile calibrated with it (``profile.evidence``).
    """

    def __init__(self, profile: VehicleProfile, vehicle_type: int | str | None = None, check_rate: bool = True,
                 rule: str | None = None) -> None:
        if not isinstance(profile, VehicleProfile):
            raise TypeError(f"StabilityDriftDetector needs a VehicleProfile, got {type(profile).__name__}")
        rule = profile.rule if rule is None else rule
        if rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
        if rule == "default" and profile.evidence is None:
            raise NotCalibratedError("the default rule needs a profile calibrated with it (recalibrate with `skydrift calibrate`), "
                                     "or use --rule paper")
        profile.check_stream(vehicle_type=vehicle_type)
        self.profile = profile
        self.rule = rule
        self.check_rate = check_rate
        self.model = QuadrotorModel(profile.model)
        norm = profile.divergence_norm()
        self._weights = norm.weights.tolist()
        self._cap = norm.square_cap
        self._norm = norm
        self._max_gap_s = float(profile.max_gap_s)
        self._k = int(profile.window_samples)
        self._nominal_dt = 1.0 / float(profile.sample_rate_hz)
        self._ev: EvidenceModel | None = profile.evidence if rule == "default" else None
        if self._ev is not None:
            ev = self._ev
            self._ev_names = ev.group_names
            # flat streaming layout: residual source index and scale coefficients per component
            src_at = {"position": 0, "velocity": 3, "attitude": 6, "rate": 9, "kinematics": 12, "specific_force": 15,
                      "angular_rate": 18, "timing": 21, "motor_balance": 22}
            self._ev_comp = []
            self._ev_group_start = []
            self._ev_group_dim = []
            for g in ev.groups:
                if (g.name not in src_at or len(g.scales) != g.dim or (g.name == "timing" and ev.interval_model is None)
                        or (g.name == "motor_balance" and ev.motor_offset is None)):
                    raise NotCalibratedError(f"the streaming detector has no residual source for group {g.name!r}")
                self._ev_group_start.append(len(self._ev_comp))
                self._ev_group_dim.append(g.dim)
                for c, sc in enumerate(g.scales):
                    b = tuple(float(x) for x in sc.beta)
                    self._ev_comp.append((src_at[g.name] + c, *b, sc.lower))
            # One window holds the paper rule's columns (D, 4 group squares: ``_PAPER_COLS``), then
            # per scored group the energy sum |u_g|^2, then the components u of the groups whose
            # shift is scored; columns are independent, so sharing the window changes no value.
            self._ev_energy = [(j, j + 1, j + 2) if d == 3 else (j,) for j, d in zip(self._ev_group_start, self._ev_group_dim)]
            self._ev_shift_comps = []
            self._ev_stat = []
            n_g = len(ev.groups)
            for gi, (g, j, d) in enumerate(zip(ev.groups, self._ev_group_start, self._ev_group_dim)):
                shift_col = -1
                if g.name in SHIFT_GROUPS:
                    shift_col = _PAPER_COLS + n_g + len(self._ev_shift_comps)
                    self._ev_shift_comps.extend(range(j, j + d))
                self._ev_stat.append((_PAPER_COLS + gi, d, g.mu[0], g.sigma[0], shift_col, g.mu[1], g.sigma[1]))
            self._ev_width = n_g + len(self._ev_shift_comps)
            self._dt_cap = sequential.DT_CAP_INTERVALS * self._nominal_dt
            self._ev_decide = [j for j, g in enumerate(ev.group_names) if g not in REPORT_ONLY_GROUPS]
            self._hover = float(profile.model.hover_thrust)
            self._drag = (float(profile.model.drag_xy_per_s), float(profile.model.drag_xy_per_s), float(profile.model.drag_z_per_s))
            self._kt = float(profile.model.thrust_accel_m_s2)
            self._sf_coef = None if ev.specific_force_fit is None else tuple(ev.specific_force_fit.coef)
            self._motor_map = None
            if ev.motor_offset is not None:
                xy = np.asarray(profile.model.rotor_xy_m, dtype=float)
                m = profile.model.torque_matrix() / float(np.mean(np.hypot(xy[:, 0], xy[:, 1])))
                self._motor_map = (*(tuple(float(x) for x in row) for row in m), tuple(ev.motor_offset))
        self.reset()

    # -- streaming ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all history (windows, decision state, counters)."""
        self._window = RollingMean(self._k, width=_PAPER_COLS + (self._ev_width if self._ev is not None else 0))
        self._paper_rule = WarningRule(self.profile.threshold, self.profile.min_duration_s, self.profile.rearm_s)
        self._prev: Sample | None = None
        self._prev_flat: tuple[float, ...] = ()
        self._prev_clock = float("nan")
        self._rate_model = None if self.profile.model.rate_model == "auto" else self.profile.model.rate_model
        self._intervals: list[float] = []
        self._rate_checked = not self.check_rate
        self.divergence = float("nan")
        self.residual: list[float] | None = None
        self.warnings: list[WarningEvent] = []
        self.paper_warnings: list[WarningEvent] = []
        self.n_samples = 0
        self.n_transitions = 0
        self.n_gaps = 0
        self.n_corrections = 0
        self.excess = float("nan")
        self.raw_excess = float("nan")
        self.group_excess: list[float] = []
        if self._ev is not None:
            self._cusum = sequential.Cusum(self._ev.kappa)
            self._limit_hold = sequential.Hold(self._ev.limit_hold_s)
            self._z_limit = self._ev.z_limit
            self._rule = WarningRule(self._ev.alarm.h, 0.0, self.profile.rearm_s)
        else:
            self._rule = self._paper_rule

    @property
    def threshold(self) -> float:
        """T of the paper rule (divergence units)."""
        return self._paper_rule.threshold

    @property
    def sd(self) -> float:
        """Current SD_t of the paper rule (NaN until the window is full)."""
        return self._window.value

    @property
    def statistic(self) -> float:
        """The decision statistic: CUSUM S_t (default rule) or SD_t (paper rule)."""
        return self._cusum.value if self._ev is not None else self._window.value

    @property
    def limit(self) -> float:
        """The alarm level of ``statistic``: h (default rule) or T (paper rule)."""
        return self._rule.threshold

    @property
    def alarm_ratio(self) -> float:
        """``statistic / limit`` (default rule: the larger of S/h and the excess over its
        limit): >= 1 means a warning condition holds or is being held (NaN while filling)."""
        lim = self._rule.threshold
        ratio = self.statistic / lim if lim > 0 else float("nan")
        if self._ev is not None and self._z_limit < math.inf:
            zr = self.raw_excess / self._z_limit
            if zr > ratio:
                return zr
        return ratio

    @property
    def in_warning(self) -> bool:
        """True from a warning until the statistic falls back to or below its limit."""
        return self._rule.in_warning

    @property
    def window_fill(self) -> float:
        """Fraction of the window filled since the last segment start (0..1)."""
        return self._window.count / self._k

    def contributions(self) -> dict[str, float]:
        """Share of each state-residual group in the paper rule's current window."""
        return contributions_from_group_means(self._window.values[1:_PAPER_COLS])

    def update(self, sample: Sample) -> WarningEvent | None:
        """Feed the next aligned sample; returns a ``WarningEvent`` of the detector's rule when one fires now."""
        x = sample.flat()  # raises SampleError on misshapen vectors
        t_s = sample.t_s
        # one sum instead of 16 checks: NaN and inf propagate through it
        if not math.isfinite(sum(x[:13], sample.thrust + t_s)):
            raise SampleError(f"sample at t_s={t_s!r} has non-finite state, thrust or time")
        t_boot = sample.t_boot_s
        clock = t_boot if math.isfinite(t_boot) else t_s
        prev = self._prev
        ev = self._ev
        window = self._window
        self.n_samples += 1
        self.divergence = float("nan")
        self.residual = None
        dt = float("nan")
        restart = prev is None or sample.segment != prev.segment
        if not restart:
            dt = clock - self._prev_clock
            if not dt > 0:
                raise SampleError(f"time does not increase: {self._prev_clock!r} -> {clock!r} s within segment {sample.segment}")
            if dt > self._max_gap_s:
                self.n_gaps += 1
                restart = True
        if restart:
            window.reset()
            if ev is not None:
                self._cusum.reset()
                self.excess = float("nan")
                self.raw_excess = float("nan")
                self.group_excess = [float("nan")] * len(self._ev_names)
        else:
            if not self._rate_checked:
                self._check_rate(dt)
            if self._rate_model is None:
                self._rate_model = _rate_model_of(prev)
            dt_rot = sample.att_t_boot_s - prev.att_t_boot_s
            xp = self._prev_flat
            pred = self.model.predict_flat(xp, prev.thrust, dt, self._rate_model, dt_rot if dt_rot >= 0.0 else None)
            r = residual_flat(x, pred)
            wt = self._weights
            if self._cap == math.inf:
                sq = [ri * ri * wi for ri, wi in zip(r, wt)]
            else:
                cap = self._cap
                sq = [min(ri * ri * wi, cap) for ri, wi in zip(r, wt)]
            g0, g1, g2, g3 = sq[0] + sq[1] + sq[2], sq[3] + sq[4] + sq[5], sq[6] + sq[7] + sq[8], sq[9] + sq[10] + sq[11]
            d = math.sqrt(g0 + g1 + g2 + g3)
            self.divergence = d
            self.residual = r
            self.n_transitions += 1
            if ev is None:
                window.update((d, g0, g1, g2, g3))
            else:
                self._update_evidence(prev, sample, xp, x, dt, r, [d, g0, g1, g2, g3])
        self._prev = sample
        self._prev_flat = x
        self._prev_clock = clock
        sd = window.value
        fired = None
        start = self._paper_rule.update(clock, sd, t_s)
        if start is not None:
            k = self._k
            group_means = [v / k for v in window.sums[1:_PAPER_COLS]]
            pe = _make_event(t_s, t_boot, start, sd, self.threshold, group_means, sample.segment)
            self.paper_warnings.append(pe)
            if ev is None:
                fired = pe
        if ev is not None:
            # the combined scheme (``sequential``): the CUSUM beyond h, or the excess held above its limit
            held = self._limit_hold.update(clock, self.raw_excess > self._z_limit)
            stat = self._cusum.value
            start = self._rule.update(clock, math.inf if held else stat, t_s)
            if start is not None:
                fired = self._default_event(sample, start, sd, "cusum" if stat > self._rule.threshold else "limit")
        if fired is not None:
            self.warnings.append(fired)
        return fired

    def _update_evidence(self, prev: Sample, cur: Sample, xp: tuple[float, ...], x: tuple[float, ...], dt: float,
                         r: list[float], row: list[float]) -> None:
        """Default rule, one transition: group residuals -> window -> excess -> CUSUM.

        ``xp``, ``x``: the two samples' ``Sample.flat()``; ``row``: the paper rule's window
        columns, extended here with the evidence columns (see ``__init__``).  Written on flat
        Python floats: numpy's per-call cost on a few 3-vectors would exceed the whole
        per-sample budget.
        """
        ev = self._ev
        kin, sf, ar, timing, mb = transition_residuals_flat(xp, x, cur.thrust, cur.t_boot_s, dt, self._kt, self._drag,
                                                            self._sf_coef, ev.interval_model, self._motor_map)
        ks = ev.kinematic_scale_m
        kn2 = kin[0] * kin[0] + kin[1] * kin[1] + kin[2] * kin[2]
        corr = ks > 0 and kn2 / 3.0 > (CORRECTION_SIGMA * ks) ** 2
        rc0, rc1 = prev.est_reset_count, cur.est_reset_count
        if rc0 == rc0 and rc1 == rc1 and rc1 != rc0:
            corr = True
        if corr:
            self.n_corrections += 1
            r = r[:3] + [0.0, 0.0, 0.0] + r[6:]
            kin = [0.0, 0.0, 0.0]
        if not (sf[0] == sf[0] and sf[1] == sf[1] and sf[2] == sf[2]):
            sf = [0.0, 0.0, 0.0]  # a missing input is neutral (the batch reports count it)
        if not (ar[0] == ar[0] and ar[1] == ar[1] and ar[2] == ar[2]):
            ar = [0.0, 0.0, 0.0]
        if timing != timing:
            timing = 0.0
        if not (mb[0] == mb[0] and mb[1] == mb[1] and mb[2] == mb[2]):
            mb = [0.0, 0.0, 0.0]
        src = r + kin + sf + ar
        src.append(timing)
        src += mb
        p0, p1, p2, p3 = regime.features_flat(x, cur.thrust, self._hover)
        sqrt = math.sqrt
        us = [src[i] / sqrt(ms if ms > lo else lo)
              for i, b0, b1, b2, b3, b4, lo in self._ev_comp
              for ms in (b0 + b1 * p0 + b2 * p1 + b3 * p2 + b4 * p3,)]
        row += [us[e[0]] * us[e[0]] + us[e[1]] * us[e[1]] + us[e[2]] * us[e[2]] if len(e) == 3 else us[e[0]] * us[e[0]]
                for e in self._ev_energy]
        row += [us[j] for j in self._ev_shift_comps]
        win = self._window
        win.update(row)
        if not win.full:
            self.excess = float("nan")
            self.raw_excess = float("nan")
            self.group_excess = [float("nan")] * len(self._ev_names)
            return
        sums = win.sums
        k = self._k
        gz = []
        for ecol, d, mu_e, sg_e, scol, mu_b, sg_b in self._ev_stat:
            z = (sums[ecol] / k / d - mu_e) / sg_e
            if scol >= 0:
                a, b, c = sums[scol] / k, sums[scol + 1] / k, sums[scol + 2] / k
                zb = (k * (a * a + b * b + c * c) / 3.0 - mu_b) / sg_b
                if zb > z:
                    z = zb
            gz.append(z)
        x_t = max([gz[j] for j in self._ev_decide]) if self._ev_decide else float("nan")
        self.raw_excess = x_t
        if ev.z_cap < x_t <= ev.z_abrupt:
            x_t = ev.z_cap
        self.group_excess = gz
        self.excess = x_t
        cap = self._dt_cap
        self._cusum.update(x_t, dt if dt < cap else cap)

    def _default_event(self, sample: Sample, start: float, sd: float, trigger: str) -> WarningEvent:
        ev = self._ev
        gz = self.group_excess
        i = max(self._ev_decide, key=lambda j: gz[j]) if gz and self._ev_decide else 0
        group = self._ev_names[i] if gz else "unknown"
        phi = regime.features_one(sample, self._hover)
        return WarningEvent(
            t_s=float(sample.t_s), t_boot_s=float(sample.t_boot_s), t_cross_s=float(start), sd=float(sd),
            threshold=float(self.threshold), dominant=group, domain=GROUP_DOMAIN.get(group, "other"),
            contributions={g: float(z) for g, z in zip(self._ev_names, gz)}, segment=int(sample.segment),
            group=group, rule="default", statistic=float(self._cusum.value), limit=float(ev.alarm.h),
            regime_unseen=tuple(regime.unseen_features(phi, ev.phi_max)), trigger=trigger,
            excess=float(self.raw_excess), excess_limit=float(self._z_limit),
        )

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
        paper_cols = np.full((n, _PAPER_COLS), np.nan, order="F")  # D_t, then the four group squares
        groups = paper_cols[:, 1:]
        # Chunks keep the temporaries in cache: ~2x faster than one pass over a long flight.
        for c0 in range(0, n, BATCH_CHUNK):
            c1 = min(n, c0 + BATCH_CHUNK + 1)
            ok = valid[c0 + 1:c1]  # transition (i-1) -> i for i in c0+1 .. c1-1
            if not ok.any():
                continue
            chunk = samples.slice(c0, c1)
            p = model.predict(chunk.slice(0, c1 - c0 - 1), dt_s=chunk.dt_s[1:], dt_rot_s=chunk.rotation_dt_s()[1:])
            if ok.all():  # slices instead of index arrays where every transition is valid (the common case)
                j, rows = slice(1, None), slice(c0 + 1, c1)
            else:
                j = np.flatnonzero(ok) + 1
                p = _take_prediction(p, j - 1)
                rows = c0 + j
            r = residuals_batch(chunk.pos_ned_m[j], chunk.vel_ned_m_s[j], chunk.q_nb[j], chunk.omega_frd_rad_s[j], p)
            residuals[rows] = r
            groups[rows] = self._norm.group_squares(r)
        # ((g0 + g1) + g2) + g3, the order of ``sum(axis=1)`` over four values and of the streaming update
        divergence = np.sqrt(groups[:, 0] + groups[:, 1] + groups[:, 2] + groups[:, 3])
        paper_cols[:, 0] = divergence
        stacked = rolling_mean_segments(paper_cols, valid, eff_seg, self._k, overwrite_values=True)
        # where no transition ended (segment start), streaming reports the emptied window: NaN too
        sd = stacked[:, 0]
        group_sd = stacked[:, 1:]
        threshold = self.profile.threshold
        clock = samples.t_boot_clock()
        paper_events = []
        for fire, start in warning_events_batch(clock, sd, threshold, self.profile.min_duration_s, self.profile.rearm_s):
            paper_events.append(_make_event(samples.t_s[fire], samples.t_boot_s[fire], samples.t_s[start], sd[fire], threshold, group_sd[fire], int(seg[fire])))
        result = DriftResult(
            t_s=samples.t_s, t_boot_s=samples.t_boot_s, divergence=divergence, sd=sd, residuals=residuals,
            group_sd=group_sd, above=sd > threshold, threshold=threshold, warnings=paper_events, segment=eff_seg,
            rule="paper", paper_warnings=paper_events, statistic=sd, statistic_limit=threshold, alarm=sd > threshold,
        )
        if self._ev is not None:
            self._run_evidence(samples, result, valid, eff_seg)
        return result

    def _run_evidence(self, samples: SampleArrays, result: DriftResult, valid: NDArray[np.bool_], eff_seg: NDArray[np.int64]) -> None:
        """Default rule over a flight (batch twin of ``_update_evidence``), filled into ``result``."""
        ev = self._ev
        gr = group_residuals(samples, self.profile.model, result.residuals, valid, ev.kinematic_scale_m,
                             ev.specific_force_fit, ev.interval_model, ev.motor_offset)
        phi = regime.features_batch(samples, self._hover)
        trace = evidence_batch(ev, gr, phi, eff_seg, self._k)
        cap = sequential.DT_CAP_INTERVALS * self._nominal_dt
        dt_c = np.minimum(np.where(valid, samples.dt_s, np.nan), cap)
        s = sequential.cusum_batch(trace.excess, dt_c, ev.kappa, eff_seg)
        clock = samples.t_boot_clock()
        events = []
        decide = np.array([g not in REPORT_ONLY_GROUPS for g in trace.groups], dtype=bool)
        # the combined scheme (``sequential``): the CUSUM beyond h, or the excess held above its limit
        over_cusum = s > ev.alarm.h
        with np.errstate(invalid="ignore"):
            held = sequential.held_batch(clock, trace.raw_excess > ev.z_limit, ev.limit_hold_s)
        for fire, start in condition_events(clock, over_cusum | held, 0.0, self.profile.rearm_s):
            gz = trace.group_z[fire]
            i = int(np.nanargmax(np.where(decide, gz, -np.inf))) if np.isfinite(gz[decide]).any() else 0
            group = trace.groups[i] if trace.groups else "unknown"
            events.append(WarningEvent(
                t_s=float(samples.t_s[fire]), t_boot_s=float(samples.t_boot_s[fire]), t_cross_s=float(samples.t_s[start]),
                sd=float(result.sd[fire]), threshold=float(result.threshold), dominant=group,
                domain=GROUP_DOMAIN.get(group, "other"),
                contributions={g: float(z) for g, z in zip(trace.groups, gz)}, segment=int(samples.segment[fire]),
                group=group, rule="default", statistic=float(s[fire]), limit=float(ev.alarm.h),
                regime_unseen=tuple(regime.unseen_features(tuple(phi[fire].tolist()), ev.phi_max)),
                trigger="cusum" if over_cusum[fire] else "limit",
                excess=float(trace.raw_excess[fire]), excess_limit=float(ev.z_limit),
            ))
        result.rule = "default"
        result.warnings = events
        result.groups = trace.groups
        result.group_excess = trace.group_z
        result.group_threshold = np.full(len(trace.groups), ev.kappa)
        result.excess = trace.excess
        result.raw_excess = trace.raw_excess
        result.excess_limit = float(ev.z_limit)
        result.alarm = over_cusum | held
        result.statistic = s
        result.statistic_limit = float(ev.alarm.h)
        result.corrections = gr.corrections
        result.absent_groups = tuple(sorted(set(trace.absent) | {g for g in trace.groups if not gr.present.get(g, False)}))


GROUP_DOMAIN = {**DOMAIN, "kinematics": "translational", "specific_force": "translational", "angular_rate": "rotational",
                "timing": "timing", "motor_balance": "rotational"}
"""Domain of every group (translational / rotational / timing)."""


def _rate_model_of(sample: Sample) -> str:
    if np.isfinite(sample.rate_sp_frd_rad_s).all():
        return "setpoint"
    if np.isfinite(sample.motors).all():
        return "motors"
    return "hold"


def _take_prediction(pred: Prediction, idx) -> Prediction:
    return Prediction(pred.pos_ned_m[idx], pred.vel_ned_m_s[idx], pred.q_nb[idx], pred.omega_frd_rad_s[idx])


def _make_event(t_s, t_boot_s, t_cross_s, sd, threshold, group_means, segment) -> WarningEvent:
    contrib = contributions_from_group_means(list(group_means))
    dominant = max(contrib, key=contrib.get)
    return WarningEvent(
        t_s=float(t_s), t_boot_s=float(t_boot_s), t_cross_s=float(t_cross_s), sd=float(sd), threshold=float(threshold),
        dominant=dominant, domain=DOMAIN[dominant], contributions=contrib, segment=int(segment),
        group=dominant, rule="paper", statistic=float(sd), limit=float(threshold), trigger="threshold",
    )
