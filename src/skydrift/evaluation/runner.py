"""Running the protocol: simulate, calibrate on nominal flights only, score every detector.

Three phases, the first and last in parallel (``concurrent.futures`` worker
processes, one rich progress bar each):

1. simulate the calibration flights;
2. calibrate the stability-drift profile (alpha = 2.5 by default) and fit the
   baselines' levels on those flights only -- never on held-out or attack runs;
3. simulate every other flight and score it with all detectors in the worker, which
   returns only the scores and a thinned trace for the figures.

A run's result depends only on its ``RunSpec`` (seed included) and the calibration,
never on the number of workers or the order of completion.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ..calibration import calibrate
from ..detector import StabilityDriftDetector
from ..errors import SkydriftError
from ..samples import SampleArrays
from . import metrics
from .baselines import CusumDetector, EwmaDetector, InnovationRatioDetector, TrackingErrorDetector
from .protocol import Protocol, RunSpec, wind_model

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

DETECTORS: tuple[str, ...] = ("stability_drift", "stability_drift_paper", "residual", "tracking", "cusum", "ewma")
"""Detector names in reports: ``stability_drift`` is the default rule, ``stability_drift_paper``
the paper's eqs. 2-5 as written, always beside it; then the baselines."""
FIRST_EXCURSION_M = 2.0
"""``lead_time_first_2m_s``: lead time to the first true tracking error above this (m) after onset."""

TRACE_DT_S = 0.1
"""Spacing of the thinned traces kept for figures (s)."""


# --------------------------------------------------------------------------------------
# Flight data independent of where it came from (simulator or recorded log)
# --------------------------------------------------------------------------------------
@dataclass
class FlightData:
    """What scoring needs from one flight.

    Attributes
    ----------
    run_id : str
        Name of the run.
    telemetry : SampleArrays
        Aligned telemetry (what the detectors see).
    truth_t_s : array (M,)
        Ground-truth times (s, same clock as ``telemetry.t_s``).
    tracking_error_m : array (M,)
        True 3D distance to the reference position (m).
    tilt_rad : array (M,) or None
        True tilt angle (rad).
    observed_error_m : array (N,)
        |estimated position - position setpoint| at the telemetry samples (m): what
        a tracking-error monitor sees; NaN where the setpoint is unknown.
    estimator_t_s : array (K,)
        Times of the estimator status messages (s).
    estimator_test_ratios : array (K, k)
        Innovation test ratios (PX4 ESTIMATOR_STATUS), NaN if not reported.
    onset_s : float
        Attack onset (s), ``nan`` if nominal.
    instability_s : dict or None
        Precomputed instability times per definition name (recorded logs, from the
        sidecar); ``None`` = compute from the ground-truth arrays.
    meta : dict
        Free-form provenance.
    """

    run_id: str
    telemetry: SampleArrays
    truth_t_s: Array
    tracking_error_m: Array
    tilt_rad: Array | None
    observed_error_m: Array
    estimator_t_s: Array
    estimator_test_ratios: Array
    onset_s: float = float("nan")
    instability_s: dict[str, float] | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def _tilt_from_truth(truth: Any) -> Array | None:
    for name in ("tilt_rad",):
        v = getattr(truth, name, None)
        if v is not None:
            return np.asarray(v, dtype=float)
    q = getattr(truth, "q_nb", None)
    if q is not None:
        q = np.asarray(q, dtype=float)
        # tilt = angle between body down axis and NED down: cos = 1 - 2(x^2 + y^2)
        c = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        return np.arccos(np.clip(c, -1.0, 1.0))
    return None


def flight_from_simulation(run_id: str, flight: Any) -> FlightData:
    """Convert a ``skydrift.sim.SimulatedFlight`` to ``FlightData``."""
    tel: SampleArrays = flight.telemetry
    truth = flight.truth
    t_truth = np.asarray(truth.t_s, dtype=float)
    err = getattr(truth, "tracking_error_m", None)
    ref = getattr(truth, "ref_pos_ned_m", None)
    if err is None:
        err = np.linalg.norm(np.asarray(truth.pos_ned_m) - np.asarray(ref), axis=1)
    if ref is not None:
        ref = np.asarray(ref, dtype=float)
        ref_at_tel = np.stack([np.interp(tel.t_s, t_truth, ref[:, j]) for j in range(3)], axis=1)
        observed = np.linalg.norm(tel.pos_ned_m - ref_at_tel, axis=1)
    else:
        observed = np.full(len(tel), np.nan)
    est_t = np.asarray(getattr(flight, "estimator_t_s", np.zeros(0)), dtype=float)
    ratios = np.asarray(getattr(flight, "estimator_test_ratios", np.zeros((0, 1))), dtype=float)
    if ratios.ndim == 1:
        ratios = ratios[:, None]
    onset = getattr(flight, "onset_s", None)
    onset = float(onset) if onset is not None else float("nan")
    meta = dict(getattr(flight, "meta", {}) or {})
    return FlightData(
        run_id=run_id,
        telemetry=tel,
        truth_t_s=t_truth,
        tracking_error_m=np.asarray(err, dtype=float),
        tilt_rad=_tilt_from_truth(truth),
        observed_error_m=observed,
        estimator_t_s=est_t,
        estimator_test_ratios=ratios,
        onset_s=onset,
        meta={k: v for k, v in meta.items() if isinstance(v, (str, int, float, bool, type(None)))},
    )


# --------------------------------------------------------------------------------------
# Simulation of one RunSpec (in a worker)
# --------------------------------------------------------------------------------------
def make_attack(spec: RunSpec) -> Any:
    """The ``skydrift.attacks`` object for ``spec`` (``None`` if nominal)."""
    if spec.attack is None:
        return None
    from .. import attacks  # imported lazily: workers only

    p = dict(spec.attack_params)
    if spec.attack == "imu_bias":
        return attacks.ImuBiasDrift(**p)
    if spec.attack == "timing_jitter":
        return attacks.TimingJitter(**p)
    raise ValueError(f"unknown attack {spec.attack!r}")


def simulate_run(spec: RunSpec) -> FlightData:
    """Fly ``spec`` in the built-in simulator."""
    from .. import sim  # imported lazily: workers only (the simulator is the heaviest import)

    config = None if spec.wind == "default" else sim.SimConfig(wind=wind_model(spec.wind))
    flight = sim.simulate(scenario=spec.scenario, attack=make_attack(spec), seed=spec.seed, duration_s=spec.duration_s,
                          config=config)
    fd = flight_from_simulation(spec.run_id, flight)
    if spec.attack is not None and not np.isfinite(fd.onset_s):
        fd.onset_s = spec.onset_s
    p = spec.attack_params
    if spec.attack == "imu_bias":
        acc, gyr = (float(np.linalg.norm(p.get(k, (0.0,)))) for k in ("accel_rate_m_s3", "gyro_rate_rad_s2"))
        fd.meta.update(attack_rate_per_s=acc if acc > 0 else gyr, magnitude_unit="m/s^2" if acc > 0 else "rad/s")
    return fd


# --------------------------------------------------------------------------------------
# Scoring
# --------------------------------------------------------------------------------------
@dataclass
class ScoringContext:
    """Everything learned from the calibration flights, shipped to the workers.

    Attributes
    ----------
    profile : VehicleProfile
        Calibrated stability-drift profile.
    baselines : dict
        Fitted baseline detectors by name.
    instability : tuple of InstabilityDefinition
        Definitions of visible instability; the first is the primary one.
    min_duration_s, rearm_s : float
        Warning persistence/re-arm rule applied to every baseline (the stability
        drift detector applies its own, with the same defaults).
    """

    profile: Any
    baselines: dict[str, Any]
    instability: tuple[metrics.InstabilityDefinition, ...] = metrics.DEFAULT_INSTABILITY
    min_duration_s: float = 0.5
    rearm_s: float = 2.0


@dataclass
class DetectorScore:
    """One detector on one run."""

    warnings_s: list[float]
    pre_onset_warnings: int
    t_alarm_s: float
    delay_s: float
    lead_time_s: dict[str, float]
    pos_error_at_alarm_m: float
    lead_time_first_2m_s: float = float("nan")
    magnitude_at_warning: float = float("nan")
    group: str | None = None
    promised_per_hour: float = float("nan")
    """False warnings per flight hour that the scoring calibration's alarm levels promise (the
    default rule: the CUSUM's and the limit's fitted tails at their levels, summed); NaN for
    detectors that state none."""

    @property
    def detected(self) -> bool:
        return bool(np.isfinite(self.t_alarm_s))


@dataclass
class RunScore:
    """All detectors on one run, plus what the report and figures need."""

    run_id: str
    scenario: str
    role: str
    attack: str | None
    variant: str
    intensity: int
    seed: int
    flight_time_s: float
    onset_s: float
    instability_s: dict[str, float]
    detectors: dict[str, DetectorScore]
    sd_mean: float
    sd_std: float
    sd_max: float
    sd_values: Array
    max_tracking_error_m: float
    trace: dict[str, Array]
    meta: dict[str, Any] = field(default_factory=dict)

    def to_row(self) -> dict[str, Any]:
        """Flat dict for the per-run CSV."""
        row: dict[str, Any] = {
            "run_id": self.run_id,
            "scenario": self.scenario,
            "role": self.role,
            "attack": self.attack or "none",
            "variant": self.variant,
            "intensity": self.intensity,
            "seed": self.seed,
            "flight_time_s": round(self.flight_time_s, 3),
            "onset_s": self.onset_s,
            "magnitude_unit": self.meta.get("magnitude_unit") or "",  # of every *_magnitude_at_warning
            "sd_mean": self.sd_mean,
            "sd_max": self.sd_max,
            "max_tracking_error_m": self.max_tracking_error_m,
        }
        for k, v in self.instability_s.items():
            row[f"instability_{k}_s"] = v
        for name, d in self.detectors.items():
            row[f"{name}_warnings"] = len(d.warnings_s)
            row[f"{name}_delay_s"] = d.delay_s
            for k, v in d.lead_time_s.items():
                row[f"{name}_lead_{k}_s"] = v
            row[f"{name}_pos_err_m"] = d.pos_error_at_alarm_m
            row[f"{name}_lead_first_2m_s"] = d.lead_time_first_2m_s
            row[f"{name}_magnitude_at_warning"] = d.magnitude_at_warning
            row[f"{name}_group"] = d.group or ""
            row[f"{name}_pre_onset_warnings"] = d.pre_onset_warnings
            if math.isfinite(d.promised_per_hour):
                row[f"{name}_promised_per_hour"] = d.promised_per_hour
        return row

    def to_summary(self) -> dict[str, Any]:
        """Per-run entry of summary.json: when each detector warned, how early, how big the attack was then."""
        return {
            "run_id": self.run_id, "scenario": self.scenario, "role": self.role, "attack": self.attack or "none",
            "variant": self.variant, "onset_s": self.onset_s, "flight_time_s": self.flight_time_s,
            "magnitude_unit": self.meta.get("magnitude_unit"),
            "detectors": {
                name: {
                    "warnings": len(d.warnings_s), "pre_onset_warnings": d.pre_onset_warnings, "t_alarm_s": d.t_alarm_s,
                    "delay_s": d.delay_s, "lead_time_s": dict(d.lead_time_s), "lead_time_first_2m_s": d.lead_time_first_2m_s,
                    "magnitude_at_warning": d.magnitude_at_warning, "group": d.group,
                }
                for name, d in self.detectors.items()
            },
        }


def _score_detector(
    t: Array, above: Array, fires: Array, onset_s: float, inst: Mapping[str, float], truth_t: Array, err: Array,
    first_2m_s: float = float("nan"), magnitude: Callable[[float], float] | None = None, groups: Sequence[str] = (),
) -> DetectorScore:
    t_alarm = metrics.alarm_time_after(t, above, fires, onset_s) if np.isfinite(onset_s) else float("nan")
    pre = int(np.sum(fires < onset_s)) if np.isfinite(onset_s) else len(fires)
    group = None
    if groups and np.isfinite(t_alarm):
        j = int(np.searchsorted(fires, t_alarm - 1e-9))
        group = groups[j] if j < len(groups) else groups[-1]
    return DetectorScore(
        warnings_s=[float(x) for x in fires],
        pre_onset_warnings=pre,
        t_alarm_s=t_alarm,
        delay_s=metrics.detection_delay(t_alarm, onset_s),
        lead_time_s={k: metrics.lead_time(v, t_alarm) for k, v in inst.items()},
        pos_error_at_alarm_m=metrics.value_at(truth_t, err, t_alarm),
        lead_time_first_2m_s=metrics.lead_time(first_2m_s, t_alarm),
        magnitude_at_warning=magnitude(t_alarm) if magnitude is not None and np.isfinite(t_alarm) else float("nan"),
        group=group,
    )


def promised_false_warnings_per_hour(profile) -> float:
    """The default rule's false warnings per nominal flight hour as its calibration fitted them: the
    CUSUM's alarm level and the limit on the excess each at their fitted tail's rate
    (``sequential.AlarmLevel.expected_per_hour``), summed (either test warns).  NaN without them."""
    ev = getattr(profile, "evidence", None)
    if ev is None:
        return float("nan")
    rate = float(ev.alarm.expected_per_hour)
    if ev.limit_alarm is not None:
        rate += float(ev.limit_alarm.expected_per_hour)
    return rate


def attack_magnitude(meta: Mapping[str, Any], onset_s: float) -> Callable[[float], float] | None:
    """The attack's magnitude at time t (s) from its ramp: bias (m/s^2 or rad/s) = rate * (t - onset);
    jitter duty cycle = duty_start + (duty_end - duty_start) * min(1, (t - onset) / ramp_s).  None if unknown."""
    rate = meta.get("attack_rate_per_s")
    if rate is not None and np.isfinite(onset_s):
        return lambda t: float(rate) * max(0.0, t - onset_s)
    d0, d1, ramp = meta.get("duty_start"), meta.get("duty_end"), meta.get("ramp_s")
    if d0 is not None and d1 is not None and ramp and np.isfinite(onset_s):
        return lambda t: float(d0) + (float(d1) - float(d0)) * min(1.0, max(0.0, t - onset_s) / float(ramp))
    return None


def _thin(t: Array, dt_s: float) -> NDArray[np.intp]:
    if t.size == 0:
        return np.zeros(0, dtype=np.intp)
    grid = np.arange(t[0], t[-1] + 1e-9, dt_s)
    return np.unique(np.clip(np.searchsorted(t, grid), 0, t.size - 1))


def drift_of(flight: FlightData, profile: Any) -> Any:
    """Run the stability-drift detector over a flight (``DriftResult``; the paper rule's SD beside the default)."""
    return StabilityDriftDetector(profile).run(flight.telemetry)


def score_flight(flight: FlightData, ctx: ScoringContext, spec: RunSpec | None = None) -> RunScore:
    """Score every detector on one flight.

    Parameters
    ----------
    flight : FlightData
        The flight (simulated or recorded).
    ctx : ScoringContext
        Calibration results.
    spec : RunSpec or None
        Run description (scenario, role, ...); from ``flight.meta`` if None.
    """
    res = drift_of(flight, ctx.profile)
    t = np.asarray(res.t_s, dtype=float)
    first_2m = float("nan")
    sd = np.asarray(res.sd, dtype=float)
    div = np.asarray(res.divergence, dtype=float)
    onset = flight.onset_s
    truth_t, err = flight.truth_t_s, flight.tracking_error_m
    if flight.instability_s is not None:
        inst = dict(flight.instability_s)
    else:
        inst = {
            d.name: metrics.instability_time(d, truth_t, onset, tracking_error_m=err, tilt_rad=flight.tilt_rad)
            for d in ctx.instability
        }
    if "gt_2m" in inst:
        first_2m = float(inst["gt_2m"])
    elif err.size and np.isfinite(onset):
        first_2m = metrics.first_crossing_time(truth_t, err, FIRST_EXCURSION_M, after_s=onset, sustain_s=0.0)
    mag = attack_magnitude(flight.meta, onset)
    dets: dict[str, DetectorScore] = {}
    above_paper = np.asarray(res.above, dtype=bool)
    fires_paper = np.asarray([w.t_s for w in res.paper_warnings], dtype=float)
    paper = _score_detector(t, above_paper, fires_paper, onset, inst, truth_t, err, first_2m, mag,
                            [w.group for w in res.paper_warnings])
    if res.rule == "default":
        above_sd = np.asarray(res.alarm, dtype=bool)  # the CUSUM beyond h or the excess held above its limit
        fires_sd = np.asarray([w.t_s for w in res.warnings], dtype=float)
        dets["stability_drift"] = _score_detector(t, above_sd, fires_sd, onset, inst, truth_t, err, first_2m, mag,
                                                  [w.group for w in res.warnings])
        dets["stability_drift"].promised_per_hour = promised_false_warnings_per_hour(ctx.profile)
    else:
        dets["stability_drift"] = paper
    dets["stability_drift_paper"] = paper

    traces: dict[str, Array] = {}
    idx = _thin(t, TRACE_DT_S)
    traces["t_s"] = t[idx]
    traces["sd"] = sd[idx]
    traces["err_t_s"] = truth_t[_thin(truth_t, TRACE_DT_S)]
    traces["tracking_error_m"] = err[_thin(truth_t, TRACE_DT_S)]

    for name, det in ctx.baselines.items():
        if name == "residual":
            bt, x = flight.estimator_t_s, flight.estimator_test_ratios
        elif name == "tracking":
            bt, x = flight.telemetry.t_s, flight.observed_error_m
        else:
            bt, x = t, div
        if bt.size == 0 or x.size == 0 or not np.isfinite(x).any():
            nan = float("nan")
            dets[name] = DetectorScore([], 0, nan, nan, {k: nan for k in inst}, nan)
            continue
        r = det.run(bt, x)
        fires = metrics.warning_fire_times(r.t_s, r.alarm, ctx.min_duration_s, ctx.rearm_s)
        dets[name] = _score_detector(r.t_s, r.alarm, fires, onset, inst, truth_t, err)
        ti = _thin(r.t_s, TRACE_DT_S)
        traces[f"{name}_t_s"] = r.t_s[ti]
        traces[f"{name}_stat"] = r.statistic[ti]

    finite = sd[np.isfinite(sd)]
    tel = flight.telemetry
    meta = dict(flight.meta)
    if spec is None:
        spec = RunSpec(
            run_id=flight.run_id,
            scenario=str(meta.get("scenario", "unknown")),
            role=str(meta.get("role", "attack" if np.isfinite(onset) else "heldout")),
            seed=int(meta.get("seed", -1)),
            duration_s=tel.duration_s,
            attack=meta.get("attack"),
            variant=str(meta.get("variant", "")),
            intensity=int(meta.get("intensity", -1)),
        )
    return RunScore(
        run_id=flight.run_id,
        scenario=spec.regime,
        role=spec.role,
        attack=spec.attack,
        variant=spec.variant,
        intensity=spec.intensity,
        seed=spec.seed,
        flight_time_s=tel.duration_s,
        onset_s=onset,
        instability_s=inst,
        detectors=dets,
        sd_mean=float(finite.mean()) if finite.size else float("nan"),
        sd_std=float(finite.std()) if finite.size else float("nan"),
        sd_max=float(finite.max()) if finite.size else float("nan"),
        sd_values=finite[:: max(1, finite.size // 2000)] if finite.size else finite,
        max_tracking_error_m=float(np.nanmax(err)) if err.size and np.isfinite(err).any() else float("nan"),
        trace=traces,
        meta=meta,
    )


# --------------------------------------------------------------------------------------
# Calibration on nominal flights
# --------------------------------------------------------------------------------------
def calibrate_context(
    flights: Sequence[FlightData],
    vehicle: str = "x500",
    alpha: float = 2.5,
    instability: tuple[metrics.InstabilityDefinition, ...] = metrics.DEFAULT_INSTABILITY,
    **calibrate_kw: Any,
) -> ScoringContext:
    """Calibrate stability drift and fit the baselines on nominal flights only."""
    if not flights:
        raise ValueError("calibration needs at least one nominal flight")
    profile = calibrate([f.telemetry for f in flights], vehicle=vehicle, alpha=alpha, **calibrate_kw)
    divs = [np.asarray(drift_of(f, profile).divergence, dtype=float) for f in flights]
    errs = [f.observed_error_m for f in flights if np.isfinite(f.observed_error_m).any()]
    ratios = [f.estimator_test_ratios for f in flights if f.estimator_test_ratios.size]
    baselines: dict[str, Any] = {"residual": InnovationRatioDetector()}
    if ratios:
        baselines["residual"].fit(ratios)
    if errs:
        baselines["tracking"] = TrackingErrorDetector().fit(errs)
    baselines["cusum"] = CusumDetector().fit(divs)
    baselines["ewma"] = EwmaDetector().fit(divs)
    return ScoringContext(
        profile=profile,
        baselines=baselines,
        instability=instability,
        # the baselines keep the 0.1 persistence of 0.5 s (the default rule has its CUSUM, the paper rule none)
        min_duration_s=max(float(getattr(profile, "min_duration_s", 0.5)), 0.5),
        rearm_s=float(getattr(profile, "rearm_s", 2.0)),
    )


# --------------------------------------------------------------------------------------
# Parallel execution
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunFailure:
    """A run that could not be simulated or scored (reported, never silently dropped)."""

    run_id: str
    error: str


def _try_simulate(simulate: Callable[[RunSpec], FlightData], spec: RunSpec) -> FlightData | RunFailure:
    try:
        return simulate(spec)
    except (SkydriftError, ValueError, FloatingPointError, OverflowError, np.linalg.LinAlgError) as exc:
        log.warning("run %s failed: %s", spec.run_id, exc)
        return RunFailure(spec.run_id, f"{type(exc).__name__}: {exc}")


def simulate_and_score(
    ctx: ScoringContext | Sequence[ScoringContext], simulate: Callable[[RunSpec], FlightData], spec: RunSpec
) -> RunScore | list[RunScore] | RunFailure:
    """Simulate one run and score it (what a worker does; returns only scores and traces).

    With several contexts (calibration variants) the flight is simulated once and scored
    with each; a list of scores comes back in the same order.
    """
    try:
        flight = simulate(spec)
        if isinstance(ctx, ScoringContext):
            return score_flight(flight, ctx, spec)
        return [score_flight(flight, c, spec) for c in ctx]
    except (SkydriftError, ValueError, FloatingPointError, OverflowError, np.linalg.LinAlgError) as exc:
        log.warning("run %s failed: %s", spec.run_id, exc)
        return RunFailure(spec.run_id, f"{type(exc).__name__}: {exc}")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def parallel_map(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int,
    description: str,
    progress: bool = True,
    executor: Executor | None = None,
) -> list[Any]:
    """``[fn(x) for x in items]`` over worker processes with a rich progress bar; order kept.

    ``workers <= 1`` runs in this process (same results; handy for tests and debugging).
    ``executor``: any ``concurrent.futures.Executor`` to use instead of a local process
    pool (e.g. ``dask.distributed.Client.get_executor()``).
    """
    results: list[Any] = [None] * len(items)
    cols = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    # progress goes to stderr: stdout stays the command's own output (``--json`` is JSON only)
    with Progress(*cols, console=Console(stderr=True), disable=not progress, transient=False) as prog:
        task = prog.add_task(description, total=len(items))
        if executor is not None:
            futs0: dict[Future, int] = {executor.submit(fn, x): i for i, x in enumerate(items)}
            for fut in as_completed(futs0):
                results[futs0[fut]] = fut.result()
                prog.advance(task)
            return results
        if workers <= 1 or len(items) <= 1:
            for i, x in enumerate(items):
                results[i] = fn(x)
                prog.advance(task)
            return results
        ex = ProcessPoolExecutor(max_workers=min(workers, len(items)), initializer=_leave_ctrl_c_to_the_parent)
        try:
            futs: dict[Future, int] = {ex.submit(fn, x): i for i, x in enumerate(items)}
            for fut in as_completed(futs):
                results[futs[fut]] = fut.result()
                prog.advance(task)
        except BaseException:
            # Ctrl-C or a failed item: stop now. Leaving a ``with`` block would wait for every item
            # already handed to a worker (about 40 s of calibrations after a Ctrl-C), so the queue is
            # dropped and the workers ended; there is no public call for the latter before Python 3.14
            # (``terminate_workers``), hence the executor's own process table
            procs = list((getattr(ex, "_processes", None) or {}).values())  # ``shutdown`` forgets them
            ex.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.terminate()
            raise
        ex.shutdown(wait=True)
    return results


def _leave_ctrl_c_to_the_parent() -> None:
    """Worker processes ignore SIGINT: a Ctrl-C reaches the whole process group, and the parent
    (``parallel_map``) stops the pool; a worker would otherwise report the interrupt as its
    item's result and go on to the next."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@dataclass
class EvaluationResult:
    """The scored protocol."""

    protocol: Protocol | None
    context: ScoringContext
    scores: list[RunScore]
    calibration_scores: list[RunScore]
    elapsed_s: float
    source: str = "simulator"
    notes: list[str] = field(default_factory=list)
    primary_instability: str | None = None
    instability_names: tuple[str, ...] | None = None
    contexts: dict[str, ScoringContext] = field(default_factory=dict)
    envelope: "EvaluationResult | None" = None
    """Secondary calibration variant: calibrated on the calibration flights plus some
    aggressive ones (``RunSpec.envelope_calibration``), scored on the rest."""
    adaptive: list[Any] = field(default_factory=list)
    """Adaptive-attacker study (``evaluation.adaptive.AdaptiveScore``), filled by ``adaptive.run_study``."""

    @property
    def instability(self) -> tuple[str, ...]:
        """Names of the instability definitions used (primary first)."""
        names = self.instability_names or tuple(d.name for d in self.context.instability)
        p = self.primary_instability or (names[0] if names else "")
        return (p,) + tuple(n for n in names if n != p) if p else tuple(names)


def run_protocol(
    protocol: Protocol,
    workers: int | None = None,
    progress: bool = True,
    alpha: float = 2.5,
    vehicle: str = "x500",
    instability: tuple[metrics.InstabilityDefinition, ...] = metrics.DEFAULT_INSTABILITY,
    simulate: Callable[[RunSpec], FlightData] = simulate_run,
    executor: Executor | None = None,
    rule: str = "default",
) -> EvaluationResult:
    """Run the whole protocol: simulate, calibrate on the calibration runs, score the rest.

    Parameters
    ----------
    protocol : Protocol
        Run list (``build_protocol``).
    workers : int or None
        Worker processes (default: all cores); 1 = in this process.
    progress : bool
        Show rich progress bars (stderr).
    alpha : float
        Threshold sensitivity (paper: 2.5); never tuned on attack runs.
    vehicle : str
        Model preset for calibration.
    instability : tuple of InstabilityDefinition
        Visible-instability definitions (first = primary).
    simulate : callable
        ``RunSpec -> FlightData`` (default: the built-in simulator); must be a
        module-level function so worker processes can receive it.
    executor : concurrent.futures.Executor or None
        Run the simulations there instead of a local process pool (see ``dask_executor``).
    rule : ``"default"`` (the paper rule scored beside it) or ``"paper"``.
    """
    t0 = time.perf_counter()
    workers = default_workers() if workers is None else int(workers)
    calib_specs = protocol.select(role="calibration")
    env_specs = [r for r in protocol.runs if r.envelope_calibration]
    first = calib_specs + env_specs
    others = [r for r in protocol.runs if r.role != "calibration" and not r.envelope_calibration]
    flights = parallel_map(
        partial(_try_simulate, simulate), first, workers, "simulate calibration flights", progress=progress, executor=executor
    )
    notes = [f"calibration run {f.run_id} failed and is not used: {f.error}" for f in flights if isinstance(f, RunFailure)]
    pairs = [(f, sp) for f, sp in zip(flights, first) if not isinstance(f, RunFailure)]
    calib_flights = [f for f, sp in pairs if not sp.envelope_calibration]
    calib_specs = [sp for f, sp in pairs if not sp.envelope_calibration]
    env_flights = [f for f, sp in pairs if sp.envelope_calibration]
    env_specs = [sp for f, sp in pairs if sp.envelope_calibration]
    first = calib_specs + env_specs
    if not calib_flights:
        raise SkydriftError("every calibration flight failed: " + "; ".join(notes))
    ctx = calibrate_context(calib_flights, vehicle=vehicle, alpha=alpha, instability=instability, rule=rule)
    calib_scores = [score_flight(f, ctx, s) for f, s in zip(calib_flights, calib_specs)]
    # The envelope flights are held out for the primary calibration.
    env_scores = [score_flight(f, ctx, s) for f, s in zip(env_flights, env_specs)]
    ctx_env = None
    if env_flights:
        ctx_env = calibrate_context(calib_flights + env_flights, vehicle=vehicle, alpha=alpha, instability=instability, rule=rule)
        env_calib_scores = [score_flight(f, ctx_env, s) for f, s in zip(calib_flights + env_flights, first)]
    del flights, calib_flights, env_flights
    contexts: ScoringContext | list[ScoringContext] = ctx if ctx_env is None else [ctx, ctx_env]
    results = parallel_map(
        partial(simulate_and_score, contexts, simulate), others, workers, "simulate + score runs", progress=progress, executor=executor
    )
    notes += [f"run {r.run_id} failed and is not scored: {r.error}" for r in results if isinstance(r, RunFailure)]
    ok = [r for r in results if not isinstance(r, RunFailure)]
    primary = [r if isinstance(r, RunScore) else r[0] for r in ok]
    elapsed = time.perf_counter() - t0
    result = EvaluationResult(
        protocol=protocol, context=ctx, scores=env_scores + primary, calibration_scores=calib_scores,
        elapsed_s=elapsed, notes=notes,
    )
    if ctx_env is not None:
        result.envelope = EvaluationResult(
            protocol=protocol, context=ctx_env, scores=[r[1] for r in ok], calibration_scores=env_calib_scores,
            elapsed_s=elapsed, notes=list(notes),
        )
    return result


def dask_executor(address: str) -> Executor:
    """A ``concurrent.futures`` executor on a Dask cluster (optional extra ``skydrift[dask]``).

    The workers need skydrift installed; the same run list and seeds give the same results.
    """
    try:
        from dask.distributed import Client  # optional dependency (skydrift[dask])
    except ImportError as exc:
        raise SkydriftError("--dask needs the optional extra: pip install 'skydrift[dask]'") from exc
    try:
        client = Client(address)
    except (OSError, TimeoutError) as exc:  # an address nobody answers on is the user's input, not a crash
        raise SkydriftError(f"--dask {address}: cannot reach the Dask scheduler ({exc})") from exc
    return _DaskExecutor(client)


class _DaskExecutor(Executor):
    """A Dask client's executor that also closes the client on ``shutdown`` (no client left reconnecting)."""

    def __init__(self, client) -> None:
        self._client = client
        self._ex = client.get_executor()

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
        return self._ex.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, **kwargs) -> None:  # type: ignore[override]
        try:
            self._ex.shutdown(wait=wait)
        finally:
            self._client.close()
