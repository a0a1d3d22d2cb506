"""The embedded demonstration: simulate, calibrate, attack, detect — no drone needed.

``run_demo`` flies a few nominal missions with the built-in simulator, calibrates a
vehicle profile on them, flies the same mission under a slow attack (IMU bias drift by
default), feeds the attacked flight's telemetry through the stability-drift detector,
and reports when the warning fired, when the flight visibly degraded (ground truth) and
the lead time between them.  ``skydrift demo`` is its command line.
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import attacks
from .alignment.logdata import autopilot_name
from .calibration import calibrate
from .detector import DriftResult, StabilityDriftDetector
from .evaluation.metrics import InstabilityDefinition, instability_time
from .jsonsafe import json_ready
from .profile import VehicleProfile

ProgressFn = Callable[[str, float], None]

CALIBRATION_S = 40.0
"""Duration of each calibration flight (s): four of them give 160 s of nominal flight, well above
calibration's 60 s minimum, and cover the square mission's corners more than twice each.  (Four
flights of 30 s gave a held-out nominal 80 s flight a false warning; 40 s ones did not.)"""


@dataclass
class DemoResult:
    """What the demo measured (times in s since the start of the attacked flight's telemetry)."""

    scenario: str
    attack: str
    seed: int
    onset_s: float
    warning_t_s: float
    warning_dominant: str | None
    instability_t_s: float
    instability_definition: str
    lead_time_s: float
    detection_delay_s: float
    tracking_error_at_warning_m: float
    profile: VehicleProfile
    result: DriftResult
    files: dict[str, str] = field(default_factory=dict)
    warning_decision: str | None = None
    """What fired the warning, in the rule's numbers (``WarningEvent.decision_text``); None without one."""

    def to_dict(self) -> dict:
        """JSON-ready summary (NaN -> None)."""
        def c(x):
            return None if isinstance(x, float) and not math.isfinite(x) else x

        return {
            "scenario": self.scenario, "attack": self.attack, "seed": self.seed, "onset_s": c(self.onset_s),
            "warning_t_s": c(self.warning_t_s), "warning_dominant": self.warning_dominant,
            "warning_decision": self.warning_decision,
            "instability_t_s": c(self.instability_t_s), "instability_definition": self.instability_definition,
            "lead_time_s": c(self.lead_time_s), "detection_delay_s": c(self.detection_delay_s),
            "tracking_error_at_warning_m": c(self.tracking_error_at_warning_m),
            "threshold": self.profile.threshold, "mu_sd": self.profile.mu_sd, "sigma_sd": self.profile.sigma_sd,
            "files": self.files,
        }


def make_attack(kind: str, onset_s: float, profile_path: str | Path | None = None):
    """The attack object of a CLI name (``none`` or one of ``skydrift.attacks.NAMES``) with default intensity.

    ``stealthy`` attacks with ``profile_path`` (the demo's freshly calibrated profile).
    """
    if kind == "none":
        return None
    if kind not in attacks.NAMES:
        raise ValueError(f"unknown attack {kind!r}: none or {', '.join(attacks.NAMES)}")
    if kind == "stealthy":
        return attacks.build(kind, onset_s=onset_s, profile=str(profile_path))
    return attacks.build(kind, onset_s=onset_s)


def run_demo(
    out_dir: str | Path = "skydrift-out/demo",
    scenario: str = "square",
    attack: str = "imu-bias",
    seed: int = 0,
    n_calibration: int = 4,
    onset_s: float = 20.0,
    instability: InstabilityDefinition | None = None,
    plot: bool = True,
    progress: ProgressFn | None = None,
    calibration_s: float = CALIBRATION_S,
    workers: int | None = None,
) -> DemoResult:
    """Run the demonstration and write its files to ``out_dir`` (see module docstring).

    Parameters
    ----------
    out_dir : folder for profile.json, warnings.jsonl, drift.csv, demo.png, summary.json, the flight.
    scenario : simulator mission (``hover``, ``slow``, ``square``, ``aggressive``).
    attack : ``none`` or a name of ``skydrift.attacks.NAMES`` (default ``imu-bias``, the accelerometer ramp;
        ``stealthy`` attacks the profile just calibrated).
    seed : seed of the attacked flight; calibration flights use seeds 1000 + i.
    n_calibration : nominal flights to calibrate on.
    calibration_s : duration of each calibration flight (s).
    workers : processes that fly the missions (default: one per core, at most one per flight); the
        flights are seeded, so the result does not depend on it.
    onset_s : attack onset (s after the mission start).
    instability : what counts as visible instability (default: true tracking error above 1 m; the nominal
        square reaches ~0.6 m on the simulator, so 0.5 m is no longer a sign of instability).
    plot : write demo.png.
    progress : called with (stage, fraction done).
    """
    from .sim import mavlink_out, simulate, warm_up  # the simulator loads only when a demo runs (every CLI command imports this module)

    instability = instability or InstabilityDefinition("track_1m", "tracking_error_m", 1.0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    step = progress or (lambda stage, frac: None)

    # The flights are independent and seeded: fly them in parallel processes (the demo's bulk of
    # time on one core).  The threshold-aware attacker needs the calibrated profile, so its
    # flight waits for the calibration.
    n_workers = max(1, min(workers or os.cpu_count() or 1, n_calibration + 1))
    profile_path = out / "profile.json"
    atk_now = attack != "stealthy"
    jobs = [(scenario, None, 1000 + i, calibration_s, None) for i in range(n_calibration)]
    if atk_now:  # its worker writes its files too, while the others fly or the profile is fitted
        jobs.append((scenario, make_attack(attack, onset_s), seed, None, out / "flight"))
    step("calibration flights", 0.0)
    flights = []
    if n_workers > 1:
        # compiled here once, inherited by the forked workers (else each compiles it on a cold cache)
        warm_up()
        with ProcessPoolExecutor(max_workers=n_workers) as ex:
            futures = [ex.submit(_fly, *job) for job in jobs]
            for k, fut in enumerate(futures):
                flights.append(fut.result())
                step("calibration flights", min(1.0, (k + 1) / n_calibration))
    else:
        for k, job in enumerate(jobs):
            flights.append(_fly(*job))
            step("calibration flights", min(1.0, (k + 1) / n_calibration))
    nominal = [f.telemetry for f in flights[:n_calibration]]
    # the simulated telemetry is a PX4 vehicle's (its HEARTBEAT says so): the profile records that, as `calibrate` does
    profile = calibrate(nominal, sources=[f"sim:{scenario}:seed={1000 + i}:duration={calibration_s:g}s" for i in range(n_calibration)],
                        autopilot=autopilot_name(mavlink_out.AUTOPILOT))
    profile.save(profile_path)

    step("attacked flight", 0.0)
    if atk_now:
        flight = flights[-1]
    else:
        flight = simulate(scenario, attack=make_attack(attack, onset_s, profile_path), seed=seed, progress=lambda f: step("attacked flight", f))
        flight.write(out / "flight")
    step("attacked flight", 1.0)
    step("detection", 0.0)
    result = StabilityDriftDetector(profile).run(flight.telemetry)
    step("detection", 1.0)
    onset = float("nan") if flight.onset_s is None else float(flight.onset_s)
    truth = flight.truth
    t_inst = instability_time(instability, truth.t_s, onset if math.isfinite(onset) else -np.inf, tracking_error_m=truth.tracking_error_m, tilt_rad=truth.tilt_rad)
    after = [w for w in result.warnings if not math.isfinite(onset) or w.t_s >= onset]
    first = after[0] if after else None
    t_warn = first.t_s if first else float("nan")
    err_at = float(np.interp(t_warn, truth.t_s, truth.tracking_error_m)) if first else float("nan")

    with (out / "warnings.jsonl").open("w") as fh:
        for w in result.warnings:
            fh.write(json.dumps(json_ready(w.to_dict()), allow_nan=False) + "\n")
    result.to_csv(out / "drift.csv", segment=flight.telemetry.segment)  # the numbering its warnings use, as analyze writes it
    files = {"profile": str(out / "profile.json"), "warnings": str(out / "warnings.jsonl"), "drift": str(out / "drift.csv"), "flight": str(out / "flight")}
    demo = DemoResult(
        scenario=scenario, attack=attack, seed=seed, onset_s=onset, warning_t_s=t_warn,
        warning_dominant=first.dominant if first else None, instability_t_s=t_inst,
        instability_definition=f"{instability.signal} > {instability.level:g} after onset",
        lead_time_s=t_inst - t_warn if first and math.isfinite(t_inst) else float("nan"),
        detection_delay_s=t_warn - onset if first and math.isfinite(onset) else float("nan"),
        tracking_error_at_warning_m=err_at, profile=profile, result=result, files=files,
        warning_decision=first.decision_text() if first else None,
    )
    if plot:
        files["plot"] = str(plot_demo(demo, flight, out / "demo.png"))
    (out / "summary.json").write_text(json.dumps(json_ready(demo.to_dict()), indent=2, allow_nan=False) + "\n")
    files["summary"] = str(out / "summary.json")
    return demo


def _fly(scenario: str, attack, seed: int, duration_s: float | None, write_to: Path | None = None):
    """One simulated flight (a module-level function, so that worker processes can run it), written
    to ``write_to`` when given."""
    from .sim import simulate  # as in run_demo

    flight = simulate(scenario, attack=attack, seed=seed, duration_s=duration_s)
    if write_to is not None:
        flight.write(write_to)
    return flight


def plot_demo(demo: DemoResult, flight, path: Path) -> Path:
    """The rule that warns, test by test against its level (``report.timeline.rule_traces``: the default
    rule's CUSUM against h and its excess against the limit, or the paper rule's SD_t against T), with
    onset / warning / instability marks; then the true tracking error.  The warning's line says what
    fired it (``WarningEvent.decision_text``)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib  # matplotlib loads only when a plot is written

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"): no display needed

    from .report.png import draw_rule_trace  # the report's drawing, with matplotlib (as above)
    from .report.timeline import rule_text, rule_traces

    r = demo.result
    traces = rule_traces(r)
    fig, axes = plt.subplots(len(traces) + 1, 1, figsize=(10, 3.2 * (len(traces) + 1)), sharex=True, constrained_layout=True)
    segment = r.segment if r.segment is not None else flight.telemetry.segment
    for ax, trace, color in zip(axes, traces, ("C0", "C4")):
        draw_rule_trace(ax, r.t_s, trace, segment, color=color)
    ax_err = axes[-1]
    ax_err.plot(flight.truth.t_s, flight.truth.tracking_error_m, color="C2", lw=1.2, label="true tracking error (m)")
    warned = "early warning" + (f": {demo.warning_decision}" if demo.warning_decision else "")
    for ax in axes:
        if math.isfinite(demo.onset_s):
            ax.axvline(demo.onset_s, color="k", ls=":", lw=1, label="attack onset")
        if math.isfinite(demo.warning_t_s):
            ax.axvline(demo.warning_t_s, color="C3", lw=1.5, label=warned)
        if math.isfinite(demo.instability_t_s):
            ax.axvline(demo.instability_t_s, color="C1", lw=1.5, label="visible instability")
        ax.legend(loc="upper left", fontsize=8)
    ax_err.set_ylabel("error (m)")
    ax_err.set_xlabel("time since telemetry start (s)")
    lead = f"lead time {demo.lead_time_s:.1f} s" if math.isfinite(demo.lead_time_s) else "no lead time"
    axes[0].set_title(f"skydrift demo: {demo.scenario} mission, {demo.attack} attack (seed {demo.seed}) — {lead}\n"
                      f"warning rule: {rule_text(r)}", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
