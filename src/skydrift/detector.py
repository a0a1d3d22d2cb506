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

from . import kernel, regime, sequential, tiered
from .consistency import CORRECTION_SIGMA, StreamPresence, present_groups
from .drift import (
    DOMAIN,
    GROUP_NAMES,
    N_RESIDUALS,
    WarningEvent,
    WarningRule,
    condition_events,
    contributions_from_group_means,
    group_shares,
    leading_index,
    nearest_test,
    warning_events_batch,
)
from .errors import NotCalibratedError, SampleError
from .evidence import REPORT_ONLY_GROUPS, SHIFT_GROUPS, EvidenceModel, GroupStatistics
from .model import QuadrotorModel
from .profile import RULES, VehicleProfile
from .samples import FLAT_FIELDS, FLAT_SIZE, N_MOTORS, Sample, SampleArrays, nominal_interval_s

BATCH_CHUNK = 65536
"""Samples per stretch of the batch path (``kernel.run`` is called once per stretch)."""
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

    def to_csv(self, path: str | Path, segment: NDArray[np.int64] | None = None) -> Path:
        """Write the time series, one row per sample (``analyze`` and ``demo`` write ``drift.csv`` so).

        Columns: ``t_s``, ``t_boot_s`` (s), ``segment`` (``segment`` when given: ``analyze`` gives the
        samples' own, the numbering its warnings use; else the result's effective segments, where
        the window restarted; empty when neither is known), ``divergence`` (D_t), ``sd`` (SD_t),
        ``threshold`` (T), ``above`` (SD_t > T, 0/1), ``contrib_<group>`` (each state group's share
        of the windowed divergence, ``drift.group_shares``); then ``statistic`` and
        ``statistic_limit`` (the rule's decision statistic and its alarm level: the CUSUM S_t
        and h, sigma*s, for the default rule; SD_t and T for the paper rule), ``alarm`` (0/1);
        and, for the default rule only, ``excess`` (the uncapped drift excess Z_t, sigma),
        ``excess_limit`` and ``z_<group>`` (each scored group's z-score).  Numbers with 6
        significant digits (``t_s`` with 6 decimals); NaN is an empty field.  The directory is
        created.
        """
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        n = len(self.t_s)
        seg = segment if segment is not None else self.segment
        shares = group_shares(self.group_sd)
        statistic = self.statistic if self.statistic is not None else self.sd
        limit = self.statistic_limit if math.isfinite(self.statistic_limit) else self.threshold
        alarm = self.alarm if self.alarm is not None else self.above
        grouped = self.group_excess is not None and self.raw_excess is not None
        header = (["t_s", "t_boot_s", "segment", "divergence", "sd", "threshold", "above"]
                  + [f"contrib_{g}" for g in GROUP_NAMES] + ["statistic", "statistic_limit", "alarm"])
        if grouped:
            header += ["excess", "excess_limit"] + [f"z_{g}" for g in self.groups]
        thr, lim, xlim = f"{self.threshold:.6g}", _fmt(limit), _fmt(self.excess_limit)
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for i in range(n):
                row = [f"{self.t_s[i]:.6f}", _fmt(self.t_boot_s[i]), "" if seg is None else int(seg[i]),
                       _fmt(self.divergence[i]), _fmt(self.sd[i]), thr, int(bool(self.above[i]))]
                row += [_fmt(v) for v in shares[i]]
                row += [_fmt(statistic[i]), lim, int(bool(alarm[i]))]
                if grouped:
                    row += [_fmt(self.raw_excess[i]), xlim] + [_fmt(v) for v in self.group_excess[i]]
                w.writerow(row)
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
        self._max_gap_s = float(profile.max_gap_s)
        self._k = int(profile.window_samples)
        self._nominal_dt = 1.0 / float(profile.sample_rate_hz)
        self._ev: EvidenceModel | None = profile.evidence if rule == "default" else None
        self._hover = float(profile.model.hover_thrust)
        if self._ev is not None:
            ev = self._ev
            self._ev_names = ev.group_names
            for g in ev.groups:
                if (g.name not in kernel.SRC_AT or len(g.scales) != g.dim or (g.name == "timing" and ev.interval_model is None)
                        or (g.name == "motor_balance" and ev.motor_offset is None)):
                    raise NotCalibratedError(f"the streaming detector has no residual source for group {g.name!r}")
            self._ev_decide = [j for j, g in enumerate(ev.group_names) if g not in REPORT_ONLY_GROUPS]
            self._limit_hold = sequential.Hold(ev.limit_hold_s)
        # the limit on the excess (``sequential``); inf: none (paper rule, profiles without one)
        self._z_limit = self._ev.z_limit if self._ev is not None else math.inf
        self._rate_fixed = None if profile.model.rate_model == "auto" else kernel.RATE_CODES[profile.model.rate_model]
        self._P, self._I, self._log_prob = self._pack(self._ev.groups if self._ev is not None else None)
        self.reset()

    def _pack(self, groups: tuple[GroupStatistics, ...] | None) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """The kernel's parameters for scoring ``groups`` (None: the paper rule only).

        One window holds the paper rule's columns (D, 4 group squares: ``kernel.PAPER_COLS``), then
        per scored group the energy sum |u_g|^2, then the components u of the groups whose shift is
        scored; columns are independent, so sharing the window changes no value.
        """
        prof = self.profile
        mp = prof.model
        norm = prof.divergence_norm()
        evidence = None
        if groups is not None:
            ev = self._ev
            comps, starts = [], []
            for g in groups:
                starts.append(len(comps))
                for c, sc in enumerate(g.scales):
                    b = tuple(float(x) for x in sc.beta)
                    comps.append((kernel.SRC_AT[g.name] + c, b, float(sc.lower)))
            n_shift = 0
            rows = []
            for gi, (g, j) in enumerate(zip(groups, starts)):
                shift_col = -1
                if g.name in SHIFT_GROUPS:
                    shift_col = kernel.PAPER_COLS + len(groups) + n_shift
                    n_shift += g.dim
                rows.append((j, g.dim, shift_col, g.name not in REPORT_ONLY_GROUPS, g.mu[0], g.sigma[0], g.mu[1], g.sigma[1]))
            motor_map = None
            if ev.motor_offset is not None and len(mp.rotor_xy_m) == N_MOTORS:
                xy = np.asarray(mp.rotor_xy_m, dtype=float)
                motor_map = mp.torque_matrix() / float(np.mean(np.hypot(xy[:, 0], xy[:, 1])))
            im = ev.interval_model
            evidence = {
                "components": comps, "groups": rows, "width": kernel.PAPER_COLS + len(groups) + n_shift,
                "kinematic_scale_m": ev.kinematic_scale_m, "correction_sigma": CORRECTION_SIGMA, "hover_thrust": self._hover,
                "specific_force_fit": None if ev.specific_force_fit is None else tuple(ev.specific_force_fit.coef),
                "motor_map": motor_map, "motor_offset": ev.motor_offset,
                "interval": None if im is None else (im.bin_s, im.max_interval_s, im.neutral_surprise, im.log_prob),
                "z_cap": ev.z_cap, "z_abrupt": ev.z_abrupt, "kappa": ev.kappa,
                "dt_cap_s": sequential.DT_CAP_INTERVALS * self._nominal_dt,
            }
        return kernel.pack(**self.model.kernel_args(), weights=norm.weights, square_cap=norm.square_cap,
                           window_samples=self._k, evidence=evidence)

    # -- streaming ------------------------------------------------------------------------
    def prepare(self) -> None:
        """Compile the streaming step now (or load it from numba's cache), not at the first sample.

        On a machine whose compile cache is empty the first ``update`` would otherwise stall for
        the compile (10-15 s of CPU on a 2-core machine) while a live link's datagrams pile up.
        Runs ``update``'s restart step (same argument types) on scratch state; the detector's own
        state is not touched.
        """
        self._restart(kernel.State(self._I), np.zeros(FLAT_SIZE), 0.0, float("nan"), float("nan"))

    def _restart(self, st: kernel.State, x: NDArray[np.float64], t_boot: float, dt: float, dt_rot: float) -> None:
        """The kernel step of a sample that ends no transition (first sample, new segment, gap): the
        window and the CUSUM of ``st`` restart."""
        kernel.step(False, x, x, 0.0, 0.0, t_boot, dt, dt_rot, 0.0, 0.0, 0, self._P, self._I, self._log_prob, st.buf,
                    st.sums, st.counters, st.work, st.res, st.gsd, st.gz, st.sc)

    def reset(self) -> None:
        """Forget all history (windows, decision state, counters)."""
        self._state = kernel.State(self._I)
        self._paper_rule = WarningRule(self.profile.threshold, self.profile.min_duration_s, self.profile.rearm_s)
        self._prev: Sample | None = None
        self._x_prev: NDArray[np.float64] | None = None  # the previous sample's flat_array()
        self._prev_clock = float("nan")
        self._rate_code = self._rate_fixed
        self._intervals: list[float] = []
        self._rate_checked = not self.check_rate
        self.divergence = float("nan")
        self._has_residual = False
        self._scored = False  # a sample was scored by the default rule since the reset
        self.warnings: list[WarningEvent] = []
        self.paper_warnings: list[WarningEvent] = []
        self.n_samples = 0
        self.n_transitions = 0
        self.n_gaps = 0
        self.n_corrections = 0
        self._presence = StreamPresence(self._ev.group_names if self._ev is not None else ())
        if self._ev is not None:
            self._limit_hold.reset()
            self._rule = WarningRule(self._ev.alarm.h, 0.0, self.profile.rearm_s)
        else:
            self._rule = self._paper_rule

    @property
    def residual(self) -> list[float] | None:
        """x_t - x̂_t of the last sample (12, see ``drift.RESIDUAL_NAMES``); None when no transition ended there."""
        return self._state.res.tolist() if self._has_residual else None

    @property
    def excess(self) -> float:
        """Drift excess Z_t of the last sample (default rule; NaN while the window fills, and in paper mode)."""
        return float(self._state.sc[kernel.O_EXCESS]) if self._ev is not None else float("nan")

    @property
    def raw_excess(self) -> float:
        """The same, uncapped (what the limit on the excess is compared with; NaN as ``excess``)."""
        return float(self._state.sc[kernel.O_RAW]) if self._ev is not None else float("nan")

    @property
    def group_excess(self) -> list[float]:
        """Per-group z-scores of the last sample (default rule; NaN while the window fills; empty before
        the first sample and in paper mode)."""
        return self._state.gz.tolist() if self._scored else []

    @property
    def threshold(self) -> float:
        """T of the paper rule (divergence units)."""
        return self._paper_rule.threshold

    @property
    def sd(self) -> float:
        """Current SD_t of the paper rule (NaN until the window is full)."""
        return float(self._state.sc[kernel.O_SD])

    @property
    def statistic(self) -> float:
        """The decision statistic: CUSUM S_t (default rule) or SD_t (paper rule)."""
        return float(self._state.sc[kernel.O_S if self._ev is not None else kernel.O_SD])

    @property
    def limit(self) -> float:
        """The alarm level of ``statistic``: h (default rule) or T (paper rule)."""
        return self._rule.threshold

    @property
    def alarm_ratio(self) -> float:
        """``statistic / limit`` (default rule: the larger of S/h and the excess over its
        limit): >= 1 means a warning condition holds or is being held (NaN while filling)."""
        return self.deciding[3]

    @property
    def leading_group(self) -> str:
        """The group carrying the most evidence now: the deciding group with the largest z (default
        rule) or the largest share of the windowed divergence (paper rule); "" before any score."""
        if self._ev is not None:
            gz = self.group_excess
            j = leading_index(gz, self._ev_decide) if gz else None
            return "" if j is None else self._ev_names[j]
        shares = self.contributions()
        return max(shares, key=shares.get) if any(v > 0 for v in shares.values()) else ""

    @property
    def deciding(self) -> tuple[str, float, float, float]:
        """The test nearest to firing now: ``(test, value, level, value / level)`` with test
        ``"cusum"`` (S, h), ``"limit"`` (the excess, its limit) or ``"threshold"`` (SD, T: the
        paper rule). What a status display shows beside ``alarm_ratio``."""
        return nearest_test("cusum" if self._ev is not None else "threshold", self.statistic,
                            self._rule.threshold, self.raw_excess, self._z_limit)

    @property
    def in_warning(self) -> bool:
        """True from a warning until the statistic falls back to or below its limit."""
        return self._rule.in_warning

    @property
    def absent_groups(self) -> tuple[str, ...]:
        """Calibrated groups whose input streams this flight has lacked so far (default rule), by
        the rule ``run`` applies to a whole flight (``consistency.present_by_count``). Their missing
        inputs are scored as neutral, so they cannot warn: say so (the monitor reports it)."""
        return self._presence.absent()

    @property
    def window_fill(self) -> float:
        """Fraction of the window filled since the last segment start (0..1)."""
        return int(self._state.counters[kernel.S_N]) / self._k

    def contributions(self) -> dict[str, float]:
        """Share of each state-residual group in the paper rule's current window."""
        return contributions_from_group_means(self._state.gsd.tolist())

    def update(self, sample: Sample) -> WarningEvent | None:
        """Feed the next aligned sample; returns a ``WarningEvent`` of the detector's rule when one fires now."""
        x = sample.flat()  # raises SampleError on misshapen vectors
        x1 = sample.flat_array()  # the kernel reads it, never writes it
        t_s = sample.t_s
        # one sum instead of 16 checks: NaN and inf propagate through it
        if not math.isfinite(sum(x[:13], sample.thrust + t_s)):
            raise SampleError(f"sample at t_s={t_s!r} has non-finite state, thrust or time")
        t_boot = sample.t_boot_s
        clock = t_boot if math.isfinite(t_boot) else t_s
        prev = self._prev
        st = self._state
        x0 = self._x_prev
        self.n_samples += 1
        dt = dt_rot = float("nan")
        valid = prev is not None and sample.segment == prev.segment
        if valid:
            dt = clock - self._prev_clock
            if not dt > 0:
                raise SampleError(f"time does not increase: {self._prev_clock!r} -> {clock!r} s within segment {sample.segment}")
            if dt > self._max_gap_s:
                self.n_gaps += 1
                valid = False
        if valid:
            if not self._rate_checked:
                self._check_rate(dt)
            if self._rate_code is None:
                self._rate_code = kernel.RATE_CODES[_rate_model_of(prev)]
            dt_rot = sample.att_t_boot_s - prev.att_t_boot_s  # NaN or negative: the kernel uses dt
            if not dt_rot >= 0.0:
                dt_rot = float("nan")
            kernel.step(True, x0, x1, prev.thrust, sample.thrust, t_boot, dt, dt_rot, prev.est_reset_count,
                        sample.est_reset_count, self._rate_code, self._P, self._I, self._log_prob, st.buf, st.sums,
                        st.counters, st.work, st.res, st.gsd, st.gz, st.sc)
        else:
            self._restart(st, x1, t_boot, dt, dt_rot)
        d, sd, _excess, s_t, corr, _raw = st.sc.tolist()
        self.divergence = d
        self._has_residual = valid
        if valid:
            self.n_transitions += 1
            self._presence.update(x, t_boot)
            if corr:
                self.n_corrections += 1
        self._prev = sample
        self._x_prev = x1
        self._prev_clock = clock
        fired = None
        start = self._paper_rule.update(clock, sd, t_s)
        if start is not None:
            pe = _make_event(t_s, t_boot, start, sd, self.threshold, st.gsd.tolist(), sample.segment)
            self.paper_warnings.append(pe)
            if self._ev is None:
                fired = pe
        if self._ev is not None:
            self._scored = True
            # the combined scheme (``sequential``): the CUSUM beyond h, or the excess held above its limit
            held = self._limit_hold.update(clock, self.raw_excess > self._z_limit)
            start = self._rule.update(clock, math.inf if held else s_t, t_s)
            if start is not None:
                fired = self._default_event(sample, start, sd, "cusum" if s_t > self._rule.threshold else "limit")
        if fired is not None:
            self.warnings.append(fired)
        return fired

    def _default_event(self, sample: Sample, start: float, sd: float, trigger: str) -> WarningEvent:
        ev = self._ev
        gz = self.group_excess
        group = self.leading_group or "unknown"
        phi = regime.features_one(sample, self._hover)
        return WarningEvent(
            t_s=float(sample.t_s), t_boot_s=float(sample.t_boot_s), t_cross_s=float(start), sd=float(sd),
            threshold=float(self.threshold), dominant=group, domain=GROUP_DOMAIN.get(group, "other"),
            contributions={g: float(z) for g, z in zip(self._ev_names, gz)}, segment=int(sample.segment),
            group=group, rule="default", statistic=self.statistic, limit=float(ev.alarm.h),
            regime_unseen=tuple(regime.unseen_features(phi, ev.phi_max)), trigger=trigger,
            excess=self.raw_excess, excess_limit=float(self._z_limit),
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
        """Stability drift over a whole flight, with the same numbers as feeding ``update``.

        The same kernel step as ``update`` (``kernel.run`` loops it), on every calibrated group; a
        group whose streams the flight mostly lacks (``consistency.present_groups``) is reported in
        ``absent_groups`` (its missing inputs are neutral: it cannot warn there).
        """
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
        rate_code = self._rate_fixed
        if rate_code is None:  # "auto": decided as ``update`` decides, on the first valid transition's first sample
            first = np.flatnonzero(valid)
            rate_code = kernel.RATE_CODES[_rate_model_of(samples.sample(int(first[0]) - 1)) if first.size else "hold"]
        ev = self._ev
        groups: tuple[GroupStatistics, ...] = ()
        absent: tuple[str, ...] = ()
        P, I, log_prob = self._P, self._I, self._log_prob
        if ev is not None:
            # Every calibrated group is scored, a missing input as neutral, as ``update`` must (it cannot
            # look ahead): a stream that starts late in the flight is scored from then on in both faces.
            # A group whose input is mostly missing is reported absent (``consistency.present_by_count``).
            present = present_groups(samples, valid, self.profile.model, ev.interval_model, ev.motor_offset)
            groups = ev.groups
            absent = tuple(sorted(g.name for g in ev.groups if not present[g.name]))
        residuals = np.empty((n, N_RESIDUALS))
        group_sd = np.empty((n, len(GROUP_NAMES)))
        group_z = np.empty((n, len(groups)))
        out = np.empty((n, kernel.N_OUT))
        dt_rot = samples.rotation_dt_s()
        fields = tuple(np.ascontiguousarray(getattr(samples, name)) for name in FLAT_FIELDS)
        buf = np.zeros((self._k, int(I[kernel.I_WIDTH])))
        sums = np.zeros(int(I[kernel.I_WIDTH]) + 1)
        counters = np.zeros(3, dtype=np.int64)
        # compiled, or interpreted while the compile cache is cold and the job short (``tiered``): same numbers
        impl = tiered.batch_kernel(n)
        work = np.empty(impl.work_size(I))
        # in stretches (each with the sample before it), the window state carried over: the same numbers
        # as one pass (the tests check it), and the interpreted fallback (NUMBA_DISABLE_JIT) stays interruptible
        for c0 in range(0, n, BATCH_CHUNK):
            lo, c1 = max(c0 - 1, 0), min(n, c0 + BATCH_CHUNK)
            impl.run(valid[lo:c1], tuple(f[lo:c1] for f in fields), samples.thrust[lo:c1], samples.t_boot_s[lo:c1],
                     dt[lo:c1], dt_rot[lo:c1], samples.est_reset_count[lo:c1], rate_code, P, I, log_prob, buf, sums,
                     counters, work, c0 - lo, residuals[lo:c1], group_sd[lo:c1], group_z[lo:c1], out[lo:c1])
        cols = out.T.copy()  # the scalar outputs as contiguous columns, in one pass
        divergence = cols[kernel.O_D]
        sd = cols[kernel.O_SD]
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
        if ev is not None:
            names = tuple(g.name for g in groups)
            excess = cols[kernel.O_EXCESS]
            raw_excess = cols[kernel.O_RAW]
            s = cols[kernel.O_S]
            events = []
            decide = [j for j, g in enumerate(names) if g not in REPORT_ONLY_GROUPS]
            # the combined scheme (``sequential``): the CUSUM beyond h, or the excess held above its limit
            over_cusum = s > ev.alarm.h
            with np.errstate(invalid="ignore"):
                held = sequential.held_batch(clock, raw_excess > ev.z_limit, ev.limit_hold_s)
            for fire, start in condition_events(clock, over_cusum | held, 0.0, self.profile.rearm_s):
                gz = group_z[fire]
                i = leading_index(gz, decide)
                group = "unknown" if i is None else names[i]
                phi = regime.features_one(samples.sample(int(fire)), self._hover)
                events.append(WarningEvent(
                    t_s=float(samples.t_s[fire]), t_boot_s=float(samples.t_boot_s[fire]), t_cross_s=float(samples.t_s[start]),
                    sd=float(sd[fire]), threshold=float(threshold), dominant=group, domain=GROUP_DOMAIN.get(group, "other"),
                    contributions={g: float(z) for g, z in zip(names, gz)}, segment=int(samples.segment[fire]),
                    group=group, rule="default", statistic=float(s[fire]), limit=float(ev.alarm.h),
                    regime_unseen=tuple(regime.unseen_features(phi, ev.phi_max)),
                    trigger="cusum" if over_cusum[fire] else "limit",
                    excess=float(raw_excess[fire]), excess_limit=float(ev.z_limit),
                ))
            result.rule = "default"
            result.warnings = events
            result.groups = names
            result.group_excess = group_z
            result.group_threshold = np.full(len(names), ev.kappa)
            result.excess = excess
            result.raw_excess = raw_excess
            result.excess_limit = float(ev.z_limit)
            result.alarm = over_cusum | held
            result.statistic = s
            result.statistic_limit = float(ev.alarm.h)
            result.corrections = cols[kernel.O_CORR] == 1.0
            result.absent_groups = absent
        return result


GROUP_DOMAIN = {**DOMAIN, "kinematics": "translational", "specific_force": "translational", "angular_rate": "rotational",
                "timing": "timing", "motor_balance": "rotational"}
"""Domain of every group (translational / rotational / timing)."""


def _rate_model_of(sample: Sample) -> str:
    if np.isfinite(sample.rate_sp_frd_rad_s).all():
        return "setpoint"
    if np.isfinite(sample.motors).all():
        return "motors"
    return "hold"


def _make_event(t_s, t_boot_s, t_cross_s, sd, threshold, group_means, segment) -> WarningEvent:
    contrib = contributions_from_group_means(list(group_means))
    dominant = max(contrib, key=contrib.get)
    return WarningEvent(
        t_s=float(t_s), t_boot_s=float(t_boot_s), t_cross_s=float(t_cross_s), sd=float(sd), threshold=float(threshold),
        dominant=dominant, domain=DOMAIN[dominant], contributions=contrib, segment=int(segment),
        group=dominant, rule="paper", statistic=float(sd), limit=float(threshold), trigger="threshold",
    )
