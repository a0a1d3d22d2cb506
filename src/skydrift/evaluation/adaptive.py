"""Adaptive-attacker study: how much damage the threshold-aware attacker does before each detector warns.

The threshold-aware attacker (``skydrift.attacks.StealthyBias``, ``stealthy``) runs a copy of
the calibrated stability-drift detector on the vehicle's telemetry and grows an
accelerometer bias only as fast as that copy's statistic stays just below its alarm level.
Two attackers fly each scenario: one aware of the default rule, one aware of the paper's rule
(eqs. 2-5, T = mu + alpha sigma).  Every such flight is scored by every detector of the
evaluation (``runner.score_flight``: the default rule, the paper rule, the baselines), and for
each detector the study reports

* ``hidden_error_m``: the largest *true* tracking error (m) between the attack onset and that
  detector's first warning -- over the whole rest of the flight if it never warns: the damage
  that stays hidden from it;
* ``bias_at_warning``: the attacker's bias (m/s^2) at that moment (at the end of the flight if
  no warning came);
* whether it warned at all.

The attacker adapts to the stability-drift detector only (its copy of it is what the issue's
threshold-aware attacker is); the baselines are scored on the same flights.  A baseline that
warns on them limits the hidden damage; one the attacker also modelled could hide more, so
for the baselines the figures are an upper bound of what they catch, not a worst case.

A run depends only on its ``AdaptiveSpec`` (seed included) and the calibration.
"""

from __future__ import annotations

import logging
import math
import tempfile
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import SkydriftError
from .protocol import RunSpec, run_seed
from .runner import RunFailure, ScoringContext, default_workers, flight_from_simulation, parallel_map, score_flight

log = logging.getLogger(__name__)

AWARE_OF: tuple[str, ...] = ("default", "paper")
"""The rule the attacker's copy of the detector applies (``VehicleProfile.rule``)."""
ATTACKER_TARGET: dict[str, str] = {"default": "stability_drift", "paper": "stability_drift_paper"}
"""The evaluation's detector name of each attacker's target."""


@dataclass(frozen=True)
class AdaptiveSpec:
    """One threshold-aware attack flight.

    Attributes
    ----------
    run_id : str
        Name (``adaptive/SCENARIO/AWARE/NN``).
    scenario : str
        Simulator mission.
    seed : int
        Flight seed.
    duration_s, onset_s : float
        Flight duration and attack onset (s).
    aware_of : str
        Rule of the attacker's detector copy, one of ``AWARE_OF``.
    """

    run_id: str
    scenario: str
    seed: int
    duration_s: float
    onset_s: float
    aware_of: str

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON fields."""
        return asdict(self)


@dataclass
class AdaptiveScore:
    """The detectors on one threshold-aware attack flight (see the module docstring for the fields)."""

    run_id: str
    scenario: str
    aware_of: str
    seed: int
    onset_s: float
    flight_time_s: float
    hidden_error_m: dict[str, float]
    warned: dict[str, bool]
    t_alarm_s: dict[str, float]
    bias_at_warning: dict[str, float]
    max_tracking_error_m: float
    attacker: dict[str, Any]

    def to_summary(self) -> dict[str, Any]:
        """Plain-JSON entry of summary.json."""
        return {
            "run_id": self.run_id, "scenario": self.scenario, "aware_of": self.aware_of, "seed": self.seed,
            "onset_s": self.onset_s, "flight_time_s": self.flight_time_s, "max_tracking_error_m": self.max_tracking_error_m,
            "attacker": dict(self.attacker),
            "detectors": {
                d: {"hidden_error_m": self.hidden_error_m[d], "warned": self.warned[d], "t_alarm_s": self.t_alarm_s[d],
                    "bias_at_warning": self.bias_at_warning[d]}
                for d in self.hidden_error_m
            },
        }


def hidden_error(t_s: ArrayLike, error_m: ArrayLike, onset_s: float, t_alarm_s: float) -> float:
    """Largest ``error_m`` at ``onset_s <= t < t_alarm_s`` (until the end if ``t_alarm_s`` is NaN).

    NaN errors are ignored.  A warning at the first sample after onset hides nothing: the
    interval holds no sample, and the error of that sample (the one the warning came with) is
    returned.  NaN only if no finite error lies at or after onset up to the warning.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(error_m, dtype=float)
    end = t_alarm_s if math.isfinite(t_alarm_s) else math.inf
    sel = (t >= onset_s) & (t < end) & np.isfinite(e)
    if sel.any():
        return float(e[sel].max())
    at = (t >= onset_s) & (t <= end) & np.isfinite(e)
    return float(e[at][0]) if at.any() else float("nan")


def adaptive_specs(
    scenarios: Sequence[str], n_seeds: int, duration_s: float, onset_s: float, base_seed: int,
    aware_of: Sequence[str] = AWARE_OF,
) -> tuple[AdaptiveSpec, ...]:
    """The study's flights: every scenario x attacker x seed (seeds from the protocol seed and run id)."""

    out = []
    for sc in scenarios:
        for rule in aware_of:
            for i in range(n_seeds):
                rid = f"adaptive/{sc}/{rule}/{i:02d}"
                out.append(AdaptiveSpec(rid, sc, run_seed(base_seed, rid), float(duration_s), float(onset_s), rule))
    return tuple(out)


def attacker_profile(ctx: ScoringContext, aware_of: str) -> Any:
    """The calibrated profile with the rule the attacker targets (``SkydriftError`` if it lacks that rule)."""
    prof = ctx.profile
    if aware_of == "default" and prof.evidence is None:
        raise SkydriftError("the profile has no default-rule calibration to attack")
    return prof if prof.rule == aware_of else replace(prof, rule=aware_of)


def run_adaptive(ctx: ScoringContext, spec: AdaptiveSpec) -> AdaptiveScore | RunFailure:
    """Fly ``spec`` in the built-in simulator against the attacker's copy of the calibrated detector and score it."""
    from .. import attacks, sim  # imported lazily: workers only

    try:
        prof = attacker_profile(ctx, spec.aware_of)
        # the attacker loads its profile from a file (as from ``skydrift calibrate``): a private one per run
        with tempfile.TemporaryDirectory(prefix="skydrift-adaptive-") as tmp:
            path = Path(tmp) / "profile.json"
            prof.save(path)
            attack = attacks.build("stealthy", onset_s=spec.onset_s, profile=str(path))
            flight = sim.simulate(scenario=spec.scenario, attack=attack, seed=spec.seed, duration_s=spec.duration_s)
        fd = flight_from_simulation(spec.run_id, flight)
        fd.onset_s = spec.onset_s
        rs = RunSpec(run_id=spec.run_id, scenario=spec.scenario, role="adaptive", seed=spec.seed, duration_s=spec.duration_s,
                     attack="stealthy", variant=spec.aware_of)
        score = score_flight(fd, ctx, rs)
    except (SkydriftError, ValueError, FloatingPointError, OverflowError, np.linalg.LinAlgError) as exc:
        log.warning("adaptive run %s failed: %s", spec.run_id, exc)
        return RunFailure(spec.run_id, f"{type(exc).__name__}: {exc}")
    t_truth = np.asarray(flight.truth.t_s, dtype=float)
    err = np.asarray(flight.truth.tracking_error_m, dtype=float)
    mag = np.asarray(flight.attack_magnitude, dtype=float)
    hidden, warned, t_alarm, bias = {}, {}, {}, {}
    for name, d in score.detectors.items():
        ta = float(d.t_alarm_s)
        hidden[name] = hidden_error(t_truth, err, spec.onset_s, ta)
        warned[name] = bool(math.isfinite(ta))
        t_alarm[name] = ta
        bias[name] = float(np.interp(ta, t_truth, mag)) if math.isfinite(ta) else float(mag[-1]) if mag.size else float("nan")
    after = t_truth >= spec.onset_s
    attacker = dict(next(iter(flight.meta.get("counters", {}).get("closed_loop_attackers", [])), {}))
    return AdaptiveScore(
        run_id=spec.run_id, scenario=spec.scenario, aware_of=spec.aware_of, seed=spec.seed, onset_s=spec.onset_s,
        flight_time_s=float(flight.duration_s), hidden_error_m=hidden, warned=warned, t_alarm_s=t_alarm,
        bias_at_warning=bias, max_tracking_error_m=float(err[after].max()) if after.any() else float("nan"),
        attacker=attacker,
    )


def summarize_adaptive(scores: Sequence[AdaptiveScore]) -> dict[str, Any]:
    """Per scenario x attacker x detector: the largest hidden error over the seeds, its mean, warned runs.

    Returns ``{"table": {scenario: {aware_of: {detector: {...}}}}, "runs": [...]}``.
    """
    table: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    groups: dict[tuple[str, str], list[AdaptiveScore]] = {}
    for s in scores:
        groups.setdefault((s.scenario, s.aware_of), []).append(s)
    for (sc, rule), runs in groups.items():
        cell: dict[str, dict[str, Any]] = {}
        for det in runs[0].hidden_error_m:
            h = np.array([r.hidden_error_m[det] for r in runs], dtype=float)
            b = np.array([r.bias_at_warning[det] for r in runs], dtype=float)
            fin = np.isfinite(h)
            cell[det] = {
                "runs": len(runs),
                "warned_runs": int(sum(r.warned[det] for r in runs)),
                "max_hidden_error_m": float(h[fin].max()) if fin.any() else None,
                "mean_hidden_error_m": float(h[fin].mean()) if fin.any() else None,
                "max_bias_at_warning": float(np.nanmax(b)) if np.isfinite(b).any() else None,
            }
        table.setdefault(sc, {})[rule] = cell
    return {"table": table, "runs": [s.to_summary() for s in scores]}


def protocol_specs(protocol: Any) -> tuple[AdaptiveSpec, ...]:
    """The study's flights of a protocol (``protocol.settings["adaptive"]``; none if it has no such entry)."""
    st = (getattr(protocol, "settings", None) or {}).get("adaptive")
    if not st:
        return ()
    return adaptive_specs(st["scenarios"], int(st["n_seeds"]), float(st["duration_s"]), float(st["onset_s"]),
                          int(protocol.seed), tuple(st.get("aware_of", AWARE_OF)))


def run_study(result: Any, protocol: Any, workers: int | None = None, progress: bool = True, executor: Any = None) -> list[AdaptiveScore]:
    """Fly the protocol's adaptive-attacker runs with ``result``'s calibration; store them in ``result.adaptive``.

    Failed runs go to ``result.notes``.  Runs only in the built-in simulator (the attacker
    lives in its control loop).  Returns the scores.
    """
    workers = default_workers() if workers is None else int(workers)
    specs = list(protocol_specs(protocol))
    if not specs:  # a protocol without the study (or not one of ours): leave the result alone
        return []
    ctx = result.context
    if ctx.profile.evidence is None:
        dropped = [s for s in specs if s.aware_of == "default"]
        specs = [s for s in specs if s.aware_of != "default"]
        if dropped:
            result.notes.append(f"adaptive study: {len(dropped)} runs against the default rule skipped (the profile has no default-rule calibration)")
    out = parallel_map(partial(run_adaptive, ctx), specs, workers, "adaptive attacker runs", progress=progress, executor=executor)
    result.notes.extend(f"adaptive run {r.run_id} failed and is not scored: {r.error}" for r in out if isinstance(r, RunFailure))
    result.adaptive = [r for r in out if not isinstance(r, RunFailure)]
    return result.adaptive
