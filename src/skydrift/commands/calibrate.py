"""``skydrift calibrate LOG... -o PROFILE.json``: a vehicle profile from nominal flight logs.

Reads every log (airborne samples only), fits the model parameters and the
nominal stability-drift baseline with ``skydrift.calibration.calibrate`` and
saves the profile.  Prints a summary table; warns (yellow) when the nominal
data are too short or too few.  Exit status 2 when a log cannot be used, the
logs disagree on their state rate, or calibration is impossible.
"""

from __future__ import annotations

import hashlib
import logging
import math
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..alignment.logdata import autopilot_name
from ..calibration import calibrate
from ..consistency import DEFAULT_GROUPS, OPTIONAL_GROUPS
from ..errors import SkydriftError, TelemetryError
from ..evaluation.sidecar import attack_label_beside
from .analyze import SYSID_HELP, read_with_progress
from .choices import ModelPreset, Norm, Rule
from .output import distinct_labels, output_file_problem, print_json, skipped_text, writable_file_problem

log = logging.getLogger(__name__)

RATE_TOLERANCE = 0.25
"""Logs whose state rates differ by more than this (relative) are not calibrated together."""


def calibrate_logs(logs: list[Path], output: Path, *, vehicle: str = "x500", alpha: float = 2.5,
                   window_s: float | None = None, norm: str = "normalized", console: Console | None = None,
                   progress: bool = False, rule: str = "default", false_alarms_per_hour: float | None = None,
                   with_groups: tuple[str, ...] = (), sysid: int | None = None,
                   ) -> tuple[Any, list[Any]]:
    """Read ``logs``, calibrate, save to ``output``; returns (profile, LogData list)."""
    console = console or Console(stderr=True)
    unknown = [g for g in with_groups if g not in OPTIONAL_GROUPS]
    if unknown:
        raise ValueError(f"--with-group: unknown group(s) {', '.join(unknown)}; optional groups: {', '.join(OPTIONAL_GROUPS)}")
    if with_groups and rule != "default":
        raise ValueError(f"--with-group {', '.join(with_groups)}: the paper rule has no groups (one norm); use --rule default")
    _check_nominal_and_distinct(logs)
    datas = []
    for p in logs:
        try:
            datas.append(read_with_progress(p, console, progress, sysid))
        except TelemetryError as exc:
            raise TelemetryError(f"cannot calibrate on {p}: {exc}") from exc
    rates = [d.sample_rate_hz for d in datas]
    ok = [r for r in rates if math.isfinite(r)]
    if ok and (max(ok) - min(ok)) / min(ok) > RATE_TOLERANCE:
        listing = ", ".join(f"{Path(d.source).name}: {r:.1f} Hz" for d, r in zip(datas, rates))
        raise TelemetryError(f"the logs have different state rates ({listing}); calibrate one profile per rate")
    # one profile per vehicle: flights of two autopilots (estimators, streams) cannot share one
    autopilots = sorted({a for d in datas if (a := autopilot_name(d.autopilot)) is not None})
    if len(autopilots) > 1:
        listing = ", ".join(f"{Path(d.source).name}: {d.autopilot}" for d in datas)
        raise TelemetryError(f"the logs come from different autopilots ({listing}); calibrate one profile per vehicle")
    kwargs: dict[str, Any] = {"vehicle": vehicle, "alpha": alpha, "norm": norm, "rule": rule,
                              "autopilot": autopilots[0] if autopilots else None}
    if false_alarms_per_hour is not None:
        kwargs["false_alarms_per_hour"] = false_alarms_per_hour
    if window_s is not None:
        kwargs["window_s"] = window_s
    if with_groups:
        kwargs["groups"] = DEFAULT_GROUPS + tuple(g for g in OPTIONAL_GROUPS if g in with_groups)
    profile = calibrate([d.samples for d in datas], sources=[str(p) for p in logs], **kwargs)
    profile.save(output)
    return profile, datas


def _check_nominal_and_distinct(logs: list[Path]) -> None:
    """Refuse (``ValueError``) a log given twice, as a path or as a copy (each flight is held out
    in turn to set the alarm levels: one scored by its own copy teaches a level far too low), and
    a log whose run sidecar labels it an attack run (an attack in the nominal data hides it)."""
    seen: dict[Any, Path] = {}
    for p in logs:
        try:
            with open(p, "rb") as f:
                key = (p.stat().st_size, hashlib.file_digest(f, "sha256").hexdigest())
        except OSError:
            continue  # not readable: the reader says why
        if key in seen:
            raise ValueError(f"{p} is the same flight as {seen[key]} (same content): give each nominal flight once")
        seen[key] = p
        labelled = attack_label_beside(p)
        if labelled is not None:
            label, sidecar = labelled
            raise ValueError(f"{p}: its run sidecar {sidecar.name} labels it an attack run ({label}); calibrate on "
                             "nominal flights only")


def register(app: typer.Typer) -> None:
    """Add the ``calibrate`` subcommand to ``app``."""

    @app.command("calibrate")
    def calibrate_cmd(
        logs: List[Path] = typer.Argument(..., metavar="LOG...", help="Nominal flight logs (.tlog, .ulg, .bin, optionally .xz)."),
        output: Path = typer.Option(..., "--out", "--output", "-o", help="Profile JSON to write."),
        vehicle: ModelPreset = typer.Option(ModelPreset.x500, "--vehicle", help="Model preset for the a-priori constants."),
        alpha: float = typer.Option(2.5, "--alpha", help="Threshold sensitivity T = mu + alpha*sigma (paper: 2.5)."),
        window_s: Optional[float] = typer.Option(None, "--window-s", help="SD window length (s); default: the calibration's."),
        norm: Norm = typer.Option(Norm.normalized, "--norm", help="Divergence norm."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars while reading."),
        rule: Rule = typer.Option(Rule.default, "--rule", help="Profile's rule: default (also calibrates the evidence groups and the CUSUM) or paper (eqs. 2-5 only)."),
        false_alarms_per_hour: Optional[float] = typer.Option(None, "--false-alarms-per-hour", help="Default rule: false-alarm rate the CUSUM alarm level is set for (default 0.01 per flight hour)."),
        as_json: bool = typer.Option(False, "--json", help="Print a summary of the profile and the flights as one JSON object on stdout (nothing else goes there)."),
        sysid: Optional[int] = typer.Option(None, "--sysid", min=1, max=255, help=SYSID_HELP),
        with_group: List[str] = typer.Option([], "--with-group", help=f"Default rule: also score this optional group (repeatable; {', '.join(OPTIONAL_GROUPS)}: actuator faults such as propeller damage, at the cost of a higher alarm level for the other groups)."),
    ) -> None:
        """Fit a vehicle profile (model parameters, nominal SD baseline, threshold) to nominal flight logs."""
        console = Console(stderr=True)
        if (problem := output_file_problem(output) or writable_file_problem("--out", output)) is not None:
            console.print("[red]error:[/red]", escape(problem), soft_wrap=True)
            raise typer.Exit(2)
        # the calibration's notes are printed below, once; its log lines would say them twice
        cal_log = logging.getLogger("skydrift.calibration")
        level = cal_log.level
        cal_log.setLevel(logging.ERROR)
        try:
            profile, datas = calibrate_logs(list(logs), output, vehicle=str(vehicle), alpha=alpha, window_s=window_s,
                                            norm=str(norm), console=console, progress=progress, rule=str(rule),
                                            false_alarms_per_hour=false_alarms_per_hour, with_groups=tuple(with_group),
                                            sysid=sysid)
        except (SkydriftError, ValueError, OSError) as exc:
            console.print("[red]error:[/red]", escape(str(exc)), soft_wrap=True)
            raise typer.Exit(2)
        finally:
            cal_log.setLevel(level)
        if as_json:
            print_json(summary_dict(profile, datas, output))
        else:
            _print(profile, datas, output)
        for d, label in zip(datas, distinct_labels([d.source for d in datas])):
            for note in d.notes:  # what the reader left out of a flight (another vehicle, damage)
                console.print(f"[yellow]note:[/yellow] {escape(label)}: {escape(str(note))}", soft_wrap=True)
        for note in profile.calibration.get("notes", []):
            console.print("[yellow]warning:[/yellow]", escape(str(note)), soft_wrap=True)

    return None


def summary_dict(profile: Any, datas: list[Any], output: Path) -> dict[str, Any]:
    """What ``calibrate --json`` prints: the profile's key numbers and the flights it learned from."""
    ev = profile.evidence
    return {
        "profile": str(output), "vehicle": profile.vehicle, "frame": profile.frame, "autopilot": profile.autopilot,
        "rule": profile.rule,
        "sample_rate_hz": profile.sample_rate_hz, "scorable_rates_hz": list(profile.scorable_rates_hz),
        "window_samples": profile.window_samples, "window_s": profile.window_s, "norm": profile.norm,
        "mu_sd": profile.mu_sd, "sigma_sd": profile.sigma_sd, "alpha": profile.alpha, "threshold": profile.threshold,
        "min_duration_s": profile.min_duration_s, "rearm_s": profile.rearm_s,
        "cusum_h": None if ev is None else ev.alarm.h, "groups": None if ev is None else list(ev.group_names),
        "notes": list(profile.calibration.get("notes", [])),
        "flights": [{"log": str(d.source), "kind": d.kind, "airborne_s": d.samples.covered_s, "samples": len(d.samples),
                     "sample_rate_hz": d.sample_rate_hz} for d in datas],
    }


def _print(profile: Any, datas: list[Any], output: Path) -> None:
    out = Console()
    t = Table(title="nominal flights")
    for c in ("log", "kind", "airborne s", "samples", "segments", "rate Hz", "skipped"):
        t.add_column(c, overflow="fold")  # file names are folded, never cut
    for d, label in zip(datas, distinct_labels([d.source for d in datas])):
        s = d.samples
        t.add_row(label, d.kind, f"{s.covered_s:.1f}", str(len(s)), str(len(set(s.segment.tolist()))),
                  f"{d.sample_rate_hz:.1f}", skipped_text(d.stats) or "–")
    out.print(t)
    p = Table(title=f"profile → {output}")
    p.add_column("parameter", no_wrap=True)
    p.add_column("value", overflow="fold")
    cal = profile.calibration
    p.add_row("vehicle / frame", f"{profile.vehicle} / {profile.frame}")
    p.add_row("state rate", f"{profile.sample_rate_hz:.2f} Hz")
    p.add_row("window", f"{profile.window_samples} samples ({profile.window_s:.2f} s)")
    p.add_row("norm", profile.norm)
    p.add_row("mu_SD, sigma_SD", f"{profile.mu_sd:.4g}, {profile.sigma_sd:.4g}")
    p.add_row("alpha", f"{profile.alpha:g}")
    p.add_row("threshold T", f"{profile.threshold:.4g}")
    p.add_row("rule", profile.rule)
    ev = profile.evidence
    if ev is not None:
        p.add_row("default rule groups", ", ".join(ev.group_names) + (f" (absent: {', '.join(ev.absent)})" if ev.absent else ""))
        p.add_row("CUSUM alarm level h", f"{ev.alarm.h:.3g} sigma*s, {ev.alarm.expected_per_hour:.2g} false warnings/h expected "
                  f"(its share {ev.alarm.target_per_hour:g}/h of the rate asked, {ev.alarm.nominal_hours * 60:.1f} nominal min)")
        if ev.limit_alarm is not None:
            p.add_row("limit on the excess", f"{ev.z_limit:.3g} sigma (held {ev.limit_hold_s:g} s; its share "
                      f"{ev.limit_alarm.target_per_hour:g}/h of the rate asked)")
    p.add_row("paper rule persistence", f"{profile.min_duration_s:.2f} s (re-arm {profile.rearm_s:.1f} s)")
    if "sd_max" in cal:
        p.add_row("max nominal SD", f"{cal['sd_max']:.4g}")
    if "nominal_duration_s" in cal:
        nf = cal.get("n_flights")
        p.add_row("nominal data", f"{nf} flight{'' if nf == 1 else 's'}, {cal['nominal_duration_s']:.0f} s airborne, "
                                  f"{cal.get('n_samples')} samples")
    out.print(p)
