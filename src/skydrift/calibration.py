"""Calibration: learn a ``VehicleProfile`` from nominal flights.

1. the telemetry state rate (``samples.nominal_interval_s``) and the gap limit;
2. the model parameters that cannot be known a priori (``model.fit_model_params``);
3. the nominal RMS of each of the 12 residuals (the ``"normalized"`` divergence);
4. the nominal SD distribution over full windows, pooled over all flights: mu_SD,
   sigma_SD, and so T = mu + alpha sigma (paper eq. 4) — the paper rule;
5. the default rule's evidence (``evidence``): per group the regime-conditioned
   residual scales and the robust reference of its windowed statistics, then the
   CUSUM alarm level h and the limit on the excess (``sequential``), sharing the asked
   false-alarm rate.  Both are fitted on *cross-validated* paths: each calibration
   flight is scored with statistics learned on the other flights, so they reflect how
   a flight the calibration has not seen behaves, not how well the calibration fits
   its own flights.  A single calibration flight is cut into ``SINGLE_FLIGHT_BLOCKS``
   contiguous stretches, each scored by what the others teach (blocked K-fold: time
   order kept, so a stretch's neighbours do not leak into it sample by sample).  That
   sees the flight's own changes of regime and noise, not how flights differ (offsets
   that hold for a whole flight), so the calibration still says to use several.

``Calibrator(...).fit(flights)`` sets the learned attributes (ending in ``_``);
``calibrate(flights, ...)`` is the one-call form returning the profile.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from datetime import datetime, timezone

import numpy as np

from . import __version__, regime, sequential
from .consistency import (DEFAULT_GROUPS, SpecificForceFit, fit_specific_force, group_residuals, mask_group_residual,
                          motor_torque_fraction, timing_residuals)
from .timing import IntervalModel, fit_interval_model
from .detector import StabilityDriftDetector
from .drift import GROUPS, N_RESIDUALS, NORMS, Threshold, elapsed_clock
from .errors import NotCalibratedError, SampleError
from .evidence import ABRUPT_MARGIN, Z_CAP, EvidenceModel, evidence_batch, fit_group_statistics
from .model import ModelParams, fit_model_params
from .profile import RULES, VehicleProfile
from .samples import SampleArrays, nominal_interval_s

log = logging.getLogger(__name__)

MIN_NOMINAL_S = 60.0
"""Less nominal flight than this (s) gives a calibration warning: the baseline is thin."""
MIN_NOMINAL_FLIGHTS = 2
MIN_STATE_RATE_HZ = 5.0
"""A state stream slower than this (Hz) gives a calibration warning (ArduPilot logs at 10 Hz work)."""
FALSE_ALARMS_PER_HOUR = 0.01
"""Default false-alarm rate the CUSUM's alarm level is set for: one per 100 flight hours."""
PERSISTENCE_FACTOR = 1.5
"""``min_duration_s=None``: learned persistence = this times the longest nominal stretch of SD above T."""
PERSISTENCE_BOUNDS_S = (0.5, 10.0)
"""``min_duration_s=None``: the learned persistence is kept within these bounds (s)."""
MIN_ALARM_EXCESS_S = 1.0
"""h is at least this many seconds of the largest excess (z_cap - kappa): no warning on less."""
SINGLE_FLIGHT_BLOCKS = 5
"""One calibration flight: its alarm level is cross-validated between this many contiguous
stretches of it (blocked K-fold, the usual 5), each scored by what the others teach."""
MIN_BLOCK_WINDOWS = 4
"""A stretch must hold this many SD windows; a shorter single flight is not cross-validated."""
MIN_SD_WINDOWS = 2
"""Nominal SD values needed, in windows: fewer leave about one independent value (no spread)."""
SCALE_BY = ("group", "component")
"""Residual normalization: one nominal RMS per group (position, velocity, attitude, rate) or per component."""


class Calibrator:
    """Fit a vehicle profile to nominal flights (see the module docstring).

    Parameters
    ----------
    vehicle : model preset (``"x500"``, ``"generic_quad"``) for the a-priori constants.
    alpha : sensitivity of T = mu + alpha sigma (paper: 2.5).
    window_s : SD window length (s); ignored when ``window_samples`` is given.
    window_samples : SD window length k (samples).
    norm : ``"normalized"`` (default) or ``"plain"`` divergence.
    rate_model : ``"auto"``, ``"setpoint"``, ``"motors"`` or ``"hold"`` (see ``model``).
    min_duration_s : paper rule's warning persistence (s); 0 (default) = the paper's
        ``SD_t > T`` as written.  ``None`` learns it as 1.5 times the longest stretch
        the nominal SD spent above T (the 0.1 behaviour).
    rearm_s : re-arm time after a warning (s).
    max_gap_intervals : an interval longer than this many nominal intervals is a gap.
    fit_drag : fit the linear drag coefficients.
    frame : airframe type recorded in the profile.
    clip_sigma : cap of one normalized residual in nominal RMS (see ``drift.DivergenceNorm``);
        None = no cap.
    scale_by : ``"group"`` (default): the normalized divergence divides each residual by
        its group's nominal RMS; ``"component"``: by its own component's.
    rule : the profile's default rule, ``"default"`` (also fits the evidence) or ``"paper"``.
    false_alarms_per_hour : the default rule's false-alarm rate (warnings per nominal
        flight hour) its CUSUM alarm level is set for.
    regime_conditioned : condition the default rule's residual scales on the flight regime.
    groups : groups the default rule scores (``consistency.DEFAULT_GROUPS``).
    autopilot : the calibration flights' autopilot (``alignment.logdata.AUTOPILOTS``), recorded
        in the profile so that it refuses another autopilot's streams; None = not known.
    """

    def __init__(
        self,
        vehicle: str = "x500",
        alpha: float = 2.5,
        window_s: float = 2.0,
        window_samples: int | None = None,
        norm: str = "normalized",
        rate_model: str = "auto",
        min_duration_s: float | None = 0.0,
        rearm_s: float = 2.0,
        max_gap_intervals: float = 5.0,
        fit_drag: bool = True,
        frame: str = "quadrotor",
        scale_by: str = "group",
        clip_sigma: float | None = None,
        rule: str = "default",
        false_alarms_per_hour: float = FALSE_ALARMS_PER_HOUR,
        regime_conditioned: bool = True,
        groups: tuple[str, ...] = DEFAULT_GROUPS,
        autopilot: str | None = None,
    ) -> None:
        if rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
        if not false_alarms_per_hour > 0:
            raise ValueError(f"false_alarms_per_hour must be > 0, got {false_alarms_per_hour!r}")
        if norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
        if scale_by not in SCALE_BY:
            raise ValueError(f"scale_by must be one of {SCALE_BY}, got {scale_by!r}")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0 (T = mu + alpha sigma, and the default rule's levels scale with it), got {alpha!r}")
        if window_samples is None and not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.vehicle = vehicle
        self.alpha = float(alpha)
        self.window_s = float(window_s)
        self.window_samples = window_samples
        self.norm = norm
        self.rate_model = rate_model
        self.min_duration_s = None if min_duration_s is None else float(min_duration_s)
        self.rearm_s = float(rearm_s)
        self.max_gap_intervals = float(max_gap_intervals)
        self.fit_drag = fit_drag
        self.frame = frame
        self.scale_by = scale_by
        self.clip_sigma = clip_sigma
        self.rule = rule
        self.false_alarms_per_hour = float(false_alarms_per_hour)
        self.regime_conditioned = bool(regime_conditioned)
        self.groups = tuple(groups)
        self.autopilot = autopilot

    def fit(self, flights: list[SampleArrays] | SampleArrays, sources: list[str] | None = None) -> "Calibrator":
        """Learn the profile from nominal flights; sets ``profile_`` and the other ``*_``."""
        if isinstance(flights, SampleArrays):
            flights = [flights]
        flights = [f.validate() for f in flights if len(f) > 1]
        if not flights:
            raise NotCalibratedError("no nominal samples to calibrate on")
        notes: list[str] = []
        dts = np.concatenate([f.transition_intervals_s() for f in flights])
        dts = dts[np.isfinite(dts) & (dts > 0)]
        if dts.size < 10:
            raise NotCalibratedError(f"only {dts.size} valid transitions in the nominal data; need far more")
        dt_nominal = nominal_interval_s(dts)
        rate = 1.0 / dt_nominal
        max_gap_s = self.max_gap_intervals * dt_nominal
        k = int(self.window_samples) if self.window_samples is not None else max(1, int(round(self.window_s * rate)))

        base = ModelParams.preset(self.vehicle)
        fit = fit_model_params(flights, base=base, rate_model=self.rate_model, fit_drag=self.fit_drag)
        notes += fit.notes
        if rate < MIN_STATE_RATE_HZ:
            notes.append(f"state rate {rate:.3g} Hz is below {MIN_STATE_RATE_HZ:g} Hz: a one-step model of the control "
                         "cycle predicts little across such intervals; stream the state faster (or log it)")
        if k < 3:
            notes.append(f"SD window of {k} sample(s): the stability drift is hardly an average; use a longer --window-s")

        def profile_with(norm: str, scale, mu: float, sigma: float) -> VehicleProfile:
            return VehicleProfile(
                vehicle=self.vehicle, frame=self.frame, model=fit.params, norm=norm, residual_scale=tuple(scale),
                window_samples=k, window_s=k / rate, sample_rate_hz=rate, max_gap_s=max_gap_s, mu_sd=mu,
                sigma_sd=sigma, alpha=self.alpha, min_duration_s=PERSISTENCE_BOUNDS_S[0], rearm_s=self.rearm_s,
                clip_sigma=self.clip_sigma if norm == "normalized" else None, autopilot=self.autopilot,
            )

        # residual RMS per component, with the fitted model
        probe = StabilityDriftDetector(profile_with("plain", np.ones(N_RESIDUALS), 0.0, 0.0), check_rate=False)
        res = np.concatenate([probe.run(f).residuals for f in flights])
        res = res[np.isfinite(res).all(axis=1)]
        rms = np.sqrt(np.mean(res**2, axis=0))
        if self.scale_by == "group":
            # one scale per group (its 3 axes pooled): an axis that is nearly silent in
            # nominal flight (e.g. yaw attitude) must not become hypersensitive
            for g in GROUPS.values():
                rms[g] = np.sqrt(np.mean(rms[g] ** 2))
        # a component that never moves (e.g. a noise-free simulation) would divide by zero
        scale = np.maximum(rms, 1e-9)

        draft = profile_with(self.norm, scale, 0.0, 0.0)
        det = StabilityDriftDetector(draft, check_rate=False)
        sd_runs = [det.run(f).sd for f in flights]
        sd_all = np.concatenate(sd_runs)
        sd_all = sd_all[np.isfinite(sd_all)]
        if sd_all.size < MIN_SD_WINDOWS * k:
            # consecutive SD values share all but one sample of their window: fewer than two windows'
            # worth is about one independent value, from which no spread (sigma_SD) can be learned
            raise NotCalibratedError(
                f"nominal flights too short for the window of {k} samples ({k / rate:.2f} s): {sd_all.size} SD value(s), "
                f"need at least {MIN_SD_WINDOWS * k} ({MIN_SD_WINDOWS} windows, {MIN_SD_WINDOWS * k / rate:.1f} s of flight "
                "beyond the first window)"
            )
        thr = Threshold(self.alpha).fit(sd_all)
        threshold = thr.value
        # on the clock the warning rule measures its persistence on (the vehicle clock, ``drift.elapsed_clock``)
        longest = max((longest_stretch_above(elapsed_clock(f.t_boot_clock()), sd, threshold) for f, sd in zip(flights, sd_runs)),
                      default=0.0)
        if self.min_duration_s is None:
            lo, hi = PERSISTENCE_BOUNDS_S
            min_duration = float(np.clip(PERSISTENCE_FACTOR * longest, lo, hi))
            if PERSISTENCE_FACTOR * longest > hi:
                notes.append(
                    f"nominal SD stayed above T for {longest:.1f} s: persistence capped at {hi:.0f} s; "
                    "the nominal flights may not be nominal, or alpha is too small"
                )
        else:
            min_duration = self.min_duration_s

        duration = float(sum(f.covered_s for f in flights))
        if duration < MIN_NOMINAL_S:
            notes.append(f"only {duration:.0f} s of nominal flight (< {MIN_NOMINAL_S:.0f} s): the baseline may be too narrow")
        if len(flights) < MIN_NOMINAL_FLIGHTS:
            notes.append(f"only {len(flights)} nominal flight(s): calibrate on several to avoid false warnings")
        for n in notes:
            log.warning("calibration: %s", n)

        evidence = None
        if self.rule == "default":
            evidence = self._fit_evidence(flights, replace(draft, mu_sd=thr.mu_, sigma_sd=thr.sigma_), k, notes)
        self.evidence_ = evidence
        self.sample_rate_hz_ = rate
        self.model_fit_ = fit
        self.residual_scale_ = scale
        self.mu_sd_ = thr.mu_
        self.sigma_sd_ = thr.sigma_
        self.n_sd_ = thr.n_
        self.notes_ = notes
        self.min_duration_s_ = min_duration
        self.longest_nominal_excursion_s_ = longest
        self.profile_ = replace(
            draft,
            mu_sd=thr.mu_,
            sigma_sd=thr.sigma_,
            min_duration_s=min_duration,
            rule=self.rule,
            evidence=evidence,
            calibration={
                "longest_nominal_excursion_s": round(longest, 3),
                "n_flights": len(flights),
                "n_samples": int(sum(len(f) for f in flights)),
                "n_transitions": fit.n_transitions,
                "n_sd_values": thr.n_,
                "nominal_duration_s": round(duration, 3),
                "translational_fit_rms_m_s2": fit.translational_rms_m_s2,
                "rotational_fit_rms_rad_s2": fit.rotational_rms_rad_s2 if math.isfinite(fit.rotational_rms_rad_s2) else None,
                "sd_max": float(sd_all.max()),
                "sources": list(sources) if sources else [],
                "notes": notes,
                "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "skydrift_version": __version__,
            },
        )
        return self

    # -- the default rule -------------------------------------------------------------
    def _prepare(self, profile: VehicleProfile, flights: list[SampleArrays], kin_scale: float | None,
                 sf_fit: SpecificForceFit | None = None, interval_model: IntervalModel | None = None,
                 motor_offset: tuple[float, float, float] | None = None):
        """Per flight: (group residuals, regime features, effective segments)."""
        det = StabilityDriftDetector(profile, check_rate=False, rule="paper")
        out = []
        for f in flights:
            r = det.run(f)
            valid = np.isfinite(r.divergence)
            gr = group_residuals(f, profile.model, r.residuals, valid, kin_scale, sf_fit, interval_model, motor_offset)
            out.append((gr, regime.features_batch(f, profile.model.hover_thrust), r.segment))
        return out

    def _group_stats(self, preps, k: int, notes: list[str] | None = None, interval_model: IntervalModel | None = None):
        stats, absent = [], []
        for g in self.groups:
            use = [(gr, phi, sg) for gr, phi, sg in preps if gr.present.get(g, False)]
            if not use:
                absent.append(g)
                continue
            if notes is not None and len(use) < len(preps):
                notes.append(f"group {g}: streams present in {len(use)} of {len(preps)} calibration flights")
            timing = g == "timing"
            # the interval distribution is the build's scheduler, not the flight regime: one scale
            stats.append(fit_group_statistics(g, [gr.residuals[g] for gr, _, _ in use], [phi for _, phi, _ in use],
                                              [gr.valid for gr, _, _ in use], [sg for _, _, sg in use], k, self.alpha,
                                              conditioned=self.regime_conditioned and not timing,
                                              single_sample_max=interval_model.max_surprise if timing and interval_model else None))
        return tuple(stats), tuple(absent)

    def _fit_evidence(self, flights: list[SampleArrays], profile: VehicleProfile, k: int, notes: list[str]) -> EvidenceModel:
        """Evidence calibration (module docstring, step 5)."""
        first = self._prepare(profile, flights, None)
        kin = np.concatenate([gr.residuals["kinematics"][gr.valid] for gr, _, _ in first])
        kin_scale = float(np.sqrt(np.mean(kin ** 2))) if kin.size else 0.0
        if not kin_scale > 0:
            kin_scale = 1e-6
        sf_fit = None
        if any(np.isfinite(f.accel_frd_m_s2).all(axis=1).any() for f in flights):
            try:
                sf_fit = fit_specific_force(np.concatenate([f.accel_frd_m_s2 for f in flights]),
                                            np.concatenate([f.q_nb for f in flights]),
                                            np.concatenate([f.vel_ned_m_s for f in flights]),
                                            np.concatenate([f.thrust for f in flights]))
            except ValueError as exc:
                notes.append(f"specific force: {exc}; the state model's thrust and drag are used")
        dt_nom = 1.0 / profile.sample_rate_hz
        # each flight's vehicle-clock transition intervals (None without a vehicle clock)
        intervals = [f.transition_intervals_s() if np.isfinite(f.t_boot_s).any() else None for f in flights]
        interval_model = None
        if "timing" in self.groups and any(iv is not None for iv in intervals):
            try:
                interval_model = fit_interval_model(np.concatenate([iv for iv in intervals if iv is not None]), dt_nom)
            except ValueError as exc:
                notes.append(f"timing: {exc}; not scored")
        # each flight's motor torque fractions at its valid transitions (the vehicle's own nominal offset:
        # centre of gravity, motor spread)
        fractions = []
        for f, (gr, _, _) in zip(flights, first):
            fractions.append(_finite_rows(motor_torque_fraction(f.motors, profile.model)[gr.valid]))
        motor_offset = None
        if "motor_balance" in self.groups:
            motor_offset = _mean_offset(fractions)
            if motor_offset is None:
                notes.append("motor balance: no motor outputs in the nominal flights; not scored")
        preps = self._prepare(profile, flights, kin_scale, sf_fit, interval_model, motor_offset)
        stats, absent = self._group_stats(preps, k, notes, interval_model)
        # the cross-validation units: the flights, or the stretches of a single flight
        units = flights
        if len(flights) == 1 and SINGLE_FLIGHT_BLOCKS > 1 and len(flights[0]) >= SINGLE_FLIGHT_BLOCKS * MIN_BLOCK_WINDOWS * k:
            units = _stretches(flights[0], SINGLE_FLIGHT_BLOCKS)
            preps = self._prepare(profile, units, kin_scale, sf_fit, interval_model, motor_offset)
            intervals = [u.transition_intervals_s() if np.isfinite(u.t_boot_s).any() else None
                         for u in units]
            fractions = [_finite_rows(motor_torque_fraction(u.motors, profile.model)[gr.valid]) for u, (gr, _, _) in
                         zip(units, preps)]
            notes.append(f"one calibration flight: the alarm level is cross-validated between {len(units)} stretches "
                         "of it, which does not show how flights differ; calibrate on several")
        elif len(flights) == 1:
            notes.append("one calibration flight: the alarm level could not be cross-validated and may be too low")
        if not stats:
            raise NotCalibratedError("no residual group has data in the nominal flights: the default rule cannot be calibrated")
        if absent:
            notes.append(f"no streams for group(s) {', '.join(absent)} in the nominal flights: not scored by the default rule")
        phi_all = np.concatenate([phi[gr.valid] for gr, phi, _ in preps])
        phi_max = tuple(float(x) for x in np.nanmax(phi_all, axis=0)) if phi_all.size else (0.0,) * len(regime.FEATURES)
        kappa = self.alpha
        placeholder = sequential.AlarmLevel(1.0, self.false_alarms_per_hour, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0)
        cap = sequential.DT_CAP_INTERVALS * dt_nom
        peaks, excess_peaks, hours, raw_max = [], [], 0.0, 0.0
        for i, f in enumerate(units):
            fold_im, fold_off, fold = interval_model, motor_offset, preps
            if len(preps) > 1 and (interval_model is not None or motor_offset is not None):
                # the held-out flight's intervals and motor outputs must not be in what it is scored against
                rest = [iv for j, iv in enumerate(intervals) if j != i and iv is not None]
                if interval_model is not None and rest:
                    try:
                        fold_im = fit_interval_model(np.concatenate(rest), dt_nom)
                    except ValueError:
                        fold_im = interval_model
                if motor_offset is not None:
                    fold_off = _mean_offset([fr for j, fr in enumerate(fractions) if j != i]) or motor_offset
                fold = [_refolded(p, ff, profile.model, fold_im, fold_off) for p, ff in zip(preps, units)]
            gr, phi, sg = fold[i]
            others = [p for j, p in enumerate(fold) if j != i]
            sub = self._group_stats(others, k, interval_model=fold_im)[0] if len(preps) > 1 else stats
            if not sub:
                sub = stats
            model = EvidenceModel(sub, kin_scale, kappa, Z_CAP, placeholder, phi_max, interval_model=fold_im,
                                  motor_offset=fold_off)
            tr = evidence_batch(model, gr, phi, sg, k)
            if tr.raw_excess is not None and np.isfinite(tr.raw_excess).any():
                raw_max = max(raw_max, float(np.nanmax(tr.raw_excess)))
                excess_peaks.append(sequential.excess_peaks(tr.raw_excess, kappa, sg))
            dt_c = np.minimum(np.where(gr.valid, f.dt_s, np.nan), cap)
            peaks.append(sequential.excursion_peaks(sequential.cusum_batch(tr.excess, dt_c, kappa, sg)))
            hours += f.covered_s / 3600.0
        # the combined scheme's false-alarm rate is shared between the CUSUM and the limit on the excess
        share = sequential.LIMIT_SHARE
        alarm = sequential.fit_alarm_level(np.concatenate(peaks), hours, (1.0 - share) * self.false_alarms_per_hour,
                                           MIN_ALARM_EXCESS_S * (Z_CAP - kappa))
        limit_alarm = sequential.fit_alarm_level(np.concatenate(excess_peaks) if excess_peaks else np.zeros(0), hours,
                                                 share * self.false_alarms_per_hour, 0.0)
        z_abrupt = max(ABRUPT_MARGIN * raw_max, 2.0 * Z_CAP)
        return EvidenceModel(stats, kin_scale, kappa, Z_CAP, alarm, phi_max, absent, sf_fit, z_abrupt, interval_model,
                             motor_offset, limit_alarm, sequential.LIMIT_HOLD_S)

    @property
    def profile(self) -> VehicleProfile:
        """The learned profile (``NotCalibratedError`` before ``fit``)."""
        if not hasattr(self, "profile_"):
            raise NotCalibratedError("Calibrator.profile read before fit()")
        return self.profile_


def _stretches(flight: SampleArrays, n: int) -> list[SampleArrays]:
    """``flight`` cut into ``n`` contiguous stretches of about equal length (time order kept)."""
    edges = np.linspace(0, len(flight), n + 1).round().astype(int)
    return [flight.slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def _finite_rows(rows: np.ndarray) -> np.ndarray:
    """The rows of (M, 3) ``rows`` without a NaN."""
    return rows[np.isfinite(rows).all(axis=1)]


def _mean_offset(fractions: list[np.ndarray]) -> tuple[float, float, float] | None:
    """Mean motor torque fraction over flights' (M, 3) rows; None with fewer than 10 rows."""
    rows = np.concatenate(fractions) if fractions else np.zeros((0, 3))
    return tuple(float(x) for x in rows.mean(axis=0)) if len(rows) >= 10 else None  # type: ignore[return-value]


def _refolded(prep, flight: SampleArrays, params, interval_model: IntervalModel | None,
              motor_offset: tuple[float, float, float] | None):
    """``prep`` (group residuals, features, segments) with its timing and motor-balance residuals
    recomputed under a fold's interval distribution and motor offset (masked as
    ``consistency.group_residuals`` masks them)."""
    gr, phi, sg = prep
    res = dict(gr.residuals)
    if interval_model is not None and gr.present.get("timing", False):
        res["timing"] = mask_group_residual(timing_residuals(flight, interval_model), gr.valid)
    if motor_offset is not None and gr.present.get("motor_balance", False):
        res["motor_balance"] = mask_group_residual(motor_torque_fraction(flight.motors, params) - np.asarray(motor_offset),
                                                   gr.valid)
    return replace(gr, residuals=res), phi, sg


def longest_stretch_above(t_s: np.ndarray, sd: np.ndarray, threshold: float) -> float:
    """Longest time (s) that ``sd`` stayed above ``threshold`` without interruption."""
    above = np.asarray(sd) > threshold
    if not above.any():
        return 0.0
    edges = np.flatnonzero(np.diff(np.r_[0, above.astype(np.int8), 0]))
    starts, ends = edges[::2], edges[1::2] - 1
    return float(np.max(t_s[ends] - t_s[starts]))


def calibrate(flights: list[SampleArrays] | SampleArrays, sources: list[str] | None = None, **kwargs) -> VehicleProfile:
    """Fit a profile to nominal flights in one call (keyword arguments as ``Calibrator``)."""
    if not isinstance(flights, (list, tuple, SampleArrays)):
        raise SampleError(f"calibrate() needs SampleArrays or a list of them, got {type(flights).__name__}")
    return Calibrator(**kwargs).fit(list(flights) if not isinstance(flights, SampleArrays) else flights, sources=sources).profile_
