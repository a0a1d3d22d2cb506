"""``skydrift analyze LOG --profile PROFILE.json --out DIR``: run the detector over a flight log.

Writes ``DIR/warnings.jsonl`` (one JSON object per warning: ``t_s`` since the
log's first message, ``t_boot_s`` on the vehicle clock, ``sd``, ``threshold``,
``dominant``, ``contributions``...), ``DIR/drift.csv`` (the SD_t time series and the rule's statistic, ``DriftResult.to_csv``),
``DIR/summary.json``, ``DIR/report.png`` and, with ``--html``, a self-contained
``DIR/report.html``.  A log the profile cannot score (state rate too low or
too high, another vehicle type: ``alignment.rate``) is unusable input: the
summary says why (``not_scored``) and the exit status is 2, never a quiet 0.
Exit status: 0 it ran; 1 it warned and ``--fail-on-warning`` was given; 2 the
input cannot be used (the message says why); 3 internal error.

Sweeps: ``skydrift analyze LOG... --out DIR`` with several logs (a day of flights) writes each
log's outputs, as above, into ``DIR/<log name>/`` and ``DIR/index.json`` (one entry per log, in
the order given: its directory, whether it was scored, its warnings or the error), running the
logs in parallel: ``--jobs N`` local processes, or ``--dask SCHEDULER`` on a Dask cluster (the
optional ``dask`` extra).  Serial, pool and Dask runs call the same per-log function
(``analyze_one``) and write the same files.  A single LOG keeps the layout above.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..alignment.logdata import WALL_CLOCK_MIN_S
from ..alignment.logs import read_log
from ..alignment.rate import not_scored_reason
from ..detector import StabilityDriftDetector
from ..errors import ProfileMismatchError, SkydriftError
from ..jsonsafe import json_ready
from ..profile import VehicleProfile
from ..report import plot_report, write_html
from ..report.timeline import rule_text

from . import EXIT_OK, EXIT_UNUSABLE, EXIT_WARNED  # noqa: F401 - re-exported
from .choices import Rule
from .output import distinct_labels, output_dir_problem, print_json, profile_file_problem, skipped_text

log = logging.getLogger(__name__)


def read_with_progress(path: Path, console: Console, show: bool, sysid: int | None = None) -> Any:
    """``read_log`` with a rich progress bar (on stderr) when ``show``; ``sysid``: the vehicle of a
    MAVLink log with several (None: the first autopilot heard)."""
    if not show:
        return read_log(path, sysid=sysid)
    with Progress(TextColumn("[bold]reading[/bold] {task.description}"), BarColumn(), TimeElapsedColumn(),
                  console=console, transient=True) as prog:
        task = prog.add_task(path.name, total=1.0)
        data = read_log(path, progress=lambda f: prog.update(task, completed=f), sysid=sysid)
    return data


SYSID_HELP = "The vehicle (MAVLink system id) to read from a .tlog that holds several; default: the first autopilot heard."


def warning_records(data: Any, result: Any) -> list[dict[str, Any]]:
    """The warnings as JSON-ready dicts (adds the UNIX time for tlogs and the log's name)."""
    out = []
    for w in result.warnings:
        d = w.to_dict()
        if data.kind == "tlog" and math.isfinite(data.t0_unix_s):
            d["t_unix_s"] = data.t0_unix_s + w.t_s
        d["log"] = Path(data.source).name
        out.append(json_ready(d))
    return out


def analyze_log(log_path: Path, profile_path: Path, out: Path, *, figure: bool = True, html: bool = False,
                console: Console | None = None, progress: bool = False, rule: str | None = None,
                sysid: int | None = None) -> dict[str, Any]:
    """Read, detect and write the outputs; returns the summary dict.

    Raises ``SkydriftError`` / ``ValueError``; ``NotScoredError`` (after writing
    ``summary.json`` with the reason) when the profile cannot score the log.
    """
    console = console or Console(stderr=True)
    profile = VehicleProfile.load(profile_path)
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:  # an earlier run's outputs in a reused folder would contradict this one,
        (out / name).unlink(missing_ok=True)  # even if this log cannot be read at all
    data = read_with_progress(log_path, console, progress, sysid)
    reason = scorable_reason(profile, data)
    if reason is None:
        try:
            result = StabilityDriftDetector(profile, rule=rule).run(data.samples)
        except ProfileMismatchError as exc:
            reason = f"not scored: {exc}"
        else:
            reason = _no_full_window_reason(data.samples, int(profile.window_samples), result.sd)
    if reason is not None:
        summary = _base_summary(log_path, profile_path, data)
        # nothing was scored: no count of warnings to give (null, not a zero that reads as 'none')
        summary.update(samples_scored=0, samples_airborne=len(data.samples), n_warnings=None, scored=False,
                       not_scored_reason=reason, notes=data.notes, reader_stats=data.stats,
                       not_scored=[{"from": float(data.all_samples.t_s[0]), "to": float(data.all_samples.t_s[-1]), "reason": reason}])
        summary = json_ready(summary)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
        raise NotScoredError(reason, summary)
    warnings = warning_records(data, result)
    with (out / "warnings.jsonl").open("w") as fh:
        for w in warnings:
            fh.write(json.dumps(w) + "\n")
    result.to_csv(out / "drift.csv", segment=data.samples.segment)
    summary = _base_summary(log_path, profile_path, data)
    summary.update({
        "scored": True,
        "rule": result.rule,
        "statistic_limit": result.statistic_limit,
        "excess_limit": result.excess_limit if math.isfinite(result.excess_limit) else None,
        "groups": list(result.groups),
        "absent_groups": list(result.absent_groups),
        "estimator_corrections": int(result.corrections.sum()) if result.corrections is not None else None,
        "paper_rule": {"threshold": result.threshold, "n_warnings": len(result.paper_warnings),
                       "first_warning_t_s": result.paper_warnings[0].t_s if result.paper_warnings else None},
        "threshold": result.threshold,
        "max_sd": float(np.nanmax(result.sd)) if np.isfinite(result.sd).any() else None,
        "n_warnings": len(warnings),
        "first_warning_t_s": warnings[0]["t_s"] if warnings else None,
        "reader_stats": data.stats,
        "notes": data.notes,
        "not_scored": data.not_scored,
    })
    summary = json_ready(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if figure or html:
        persistence = float(profile.min_duration_s)
        plot_report(data, result, out / "report.png", persistence_s=persistence)
        if html:
            write_html(out / "report.html", data=data, result=result, persistence_s=persistence,
                       summary={k: v for k, v in summary.items() if k != "reader_stats"} | {"reader_stats": data.stats},
                       warnings=warnings)
    summary["_result"] = result
    summary["_data"] = data
    return summary


def _no_full_window_reason(samples, window: int, sd: np.ndarray) -> str | None:
    """Why nothing was scored when no stretch of the flight filled one SD window (else None).

    A flight broken into stretches shorter than the window (gaps, clock resets, dropped
    packets) has no stability drift anywhere: that is "not scored", never "no warning".
    """
    if len(sd) == 0 or np.isfinite(sd).any():
        return None
    _, counts = np.unique(samples.segment, return_counts=True)
    longest = int(counts.max()) if len(counts) else 0
    # the window averages transitions: a stretch of n samples holds n - 1 of them
    return (f"not scored: no stretch of the {len(samples)} airborne samples filled the SD window of {window} "
            f"transitions ({window + 1} samples in a row); {len(counts)} stretch(es), the longest {longest} samples "
            f"({max(longest - 1, 0)} transitions); see the reader's counts for what broke them")


OUTPUT_FILES = ("warnings.jsonl", "drift.csv", "summary.json", "report.png", "report.html")
"""What ``analyze_log`` writes into its folder; removed first, so that none is left from an earlier run."""


class NotScoredError(SkydriftError, ValueError):
    """The profile cannot score this log (rate, vehicle type, autopilot); the message says why.
    ``summary``: the summary.json written for it."""

    def __init__(self, reason: str, summary: dict[str, Any] | None = None) -> None:
        super().__init__(reason)
        self.summary = summary or {}


def scorable_reason(profile: Any, data: Any) -> str | None:
    """Why ``profile`` cannot score ``data`` (``LogData``), None when it can (``alignment.rate``)."""
    return not_scored_reason(profile, stream=data.state_stream, rate_hz=data.state_rate_hz,
                             vehicle_type=data.vehicle_type, autopilot=data.autopilot)


def analyze_one(task: dict[str, Any]) -> dict[str, Any]:
    """One log of a sweep: ``analyze_log`` into ``task["out"]``; returns its index entry (JSON-ready).

    ``task``: ``log``, ``profile``, ``out`` (paths as str), ``figure``, ``html``, ``rule``, ``sysid``.  Unusable
    input is an entry with ``status`` "not_scored" or "error" and the reason, never an exception, so
    that one bad log does not stop a sweep.  Module-level and picklable: process pools and Dask
    workers call it as the serial loop does.
    """
    log_path, out = Path(task["log"]), Path(task["out"])
    entry: dict[str, Any] = {"log": str(log_path), "out": out.name}
    try:
        summary = analyze_log(log_path, Path(task["profile"]), out, figure=bool(task["figure"]), html=bool(task["html"]),
                              console=Console(stderr=True, quiet=True), progress=False, rule=task.get("rule"),
                              sysid=task.get("sysid"))
    except NotScoredError as exc:
        return entry | {"status": "not_scored", "reason": str(exc), "n_warnings": None}
    except (SkydriftError, ValueError, OSError) as exc:
        return entry | {"status": "error", "reason": f"{type(exc).__name__}: {exc}", "n_warnings": None}
    return entry | {"status": "ok", "n_warnings": summary["n_warnings"], "first_warning_t_s": summary["first_warning_t_s"],
                    "samples_scored": summary["samples_scored"], "rule": summary["rule"]}


def sweep_dirs(logs: list[Path]) -> list[str]:
    """One output directory name per log: its file name without the compression suffix, made unique."""
    names: list[str] = []
    seen: set[str] = set()
    for p in logs:
        base = p.name[:-3] if p.name.endswith(".xz") else p.name
        name, k = base, 2
        while name in seen:
            name, k = f"{base}-{k}", k + 1
        seen.add(name)
        names.append(name)
    return names


def run_sweep(logs: list[Path], profile: Path, out: Path, *, jobs: int = 1, dask: str | None = None, figure: bool = True,
              html: bool = False, rule: str | None = None, progress: bool = False,
              sysid: int | None = None) -> dict[str, Any]:
    """Analyze many logs (serially, over ``jobs`` processes, or on the Dask scheduler ``dask``); write
    ``out/<log name>/`` per log and ``out/index.json``; returns the index."""
    from ..evaluation.runner import dask_executor, parallel_map  # imported when used: the evaluation package is heavy, a one-log analyze does not need it

    out.mkdir(parents=True, exist_ok=True)
    tasks = [{"log": str(p), "profile": str(profile), "out": str(out / d), "figure": figure, "html": html, "rule": rule,
              "sysid": sysid} for p, d in zip(logs, sweep_dirs(logs))]
    executor = dask_executor(dask) if dask else None
    try:
        entries = parallel_map(analyze_one, tasks, jobs, "analyze logs", progress=progress, executor=executor)
    finally:
        if executor is not None:
            executor.shutdown(wait=True)
    index = {
        "profile": str(profile),
        "n_logs": len(entries),
        "n_scored": sum(e["status"] == "ok" for e in entries),
        "n_warned": sum(e["status"] == "ok" and e["n_warnings"] > 0 for e in entries),
        "n_unusable": sum(e["status"] != "ok" for e in entries),
        "logs": entries,
    }
    (out / "index.json").write_text(json.dumps(json_ready(index), indent=2, default=str) + "\n")
    return index


def _base_summary(log_path: Path, profile_path: Path, data: Any) -> dict[str, Any]:
    return {
        "log": str(log_path),
        "profile": str(profile_path),
        "kind": data.kind,
        "autopilot": data.autopilot,
        "vehicle_type": data.vehicle_type,
        # a wall-clock start only (a ULog starts on the vehicle's boot clock: that is t0_boot_s)
        "t0_unix_s": data.t0_unix_s if data.t0_unix_s >= WALL_CLOCK_MIN_S else None,
        "t0_boot_s": data.t0_unix_s if 0.0 <= data.t0_unix_s < WALL_CLOCK_MIN_S else None,
        "samples_scored": len(data.samples),
        "airborne_rule": data.airborne_rule,
        "sample_rate_hz": data.sample_rate_hz,
        "state_stream": data.state_stream,
        "state_rate_hz": data.state_rate_hz,
    }


def register(app: typer.Typer) -> None:
    """Add the ``analyze`` subcommand to ``app``."""

    @app.command("analyze")
    def analyze(
        log_files: list[Path] = typer.Argument(..., metavar="LOG...", help="Flight log(s): .tlog, .ulg, .bin (optionally .xz). Several: a sweep, each log's outputs in DIR/<log name>/ plus DIR/index.json."),
        profile: Path = typer.Option(..., "--profile", "-p", help="Vehicle profile from `skydrift calibrate`."),
        out: Path = typer.Option(..., "--out", "-o", help="Output directory."),
        fail_on_warning: bool = typer.Option(False, "--fail-on-warning", help="Exit with status 1 when a warning was raised."),
        html: bool = typer.Option(False, "--html/--no-html", help="Also write a self-contained report.html."),
        figure: bool = typer.Option(True, "--figure/--no-figure", help="Draw report.png."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar while reading."),
        rule: Optional[Rule] = typer.Option(None, "--rule", help="Decision rule: default (specific evidence + CUSUM) or paper (eqs. 2-5 as written). Default: the profile's. The paper rule's SD and warnings are reported in both."),
        as_json: bool = typer.Option(False, "--json", help="Print summary.json as one JSON object on stdout (nothing else goes there)."),
        jobs: int = typer.Option(1, "--jobs", "-j", help="Several logs: analyze this many at once (local processes)."),
        dask: Optional[str] = typer.Option(None, "--dask", help="Several logs: run them on this Dask scheduler (address, e.g. tcp://HOST:8786); needs the 'dask' extra."),
        sysid: Optional[int] = typer.Option(None, "--sysid", min=1, max=255, help=SYSID_HELP),
    ) -> None:
        """Run the stability-drift detector over flight log(s) and write warnings, SD_t and a report."""
        console = Console(stderr=True)
        if jobs < 1:
            console.print(f"[red]error:[/red] --jobs must be at least 1, got {jobs}")
            raise typer.Exit(EXIT_UNUSABLE)
        if (problem := output_dir_problem(out) or profile_file_problem(profile)) is not None:
            console.print("[red]error:[/red]", escape(problem), soft_wrap=True)
            raise typer.Exit(EXIT_UNUSABLE)
        if len(log_files) > 1:
            _sweep(console, log_files, profile, out, jobs=jobs, dask=dask, figure=figure, html=html,
                   rule=None if rule is None else str(rule), progress=progress, fail_on_warning=fail_on_warning,
                   as_json=as_json, sysid=sysid)
            return
        log_file = log_files[0]
        if dask or jobs > 1:
            console.print("note: --jobs and --dask apply to several logs; one log is analyzed here, as always")
        try:
            summary = analyze_log(log_file, profile, out, figure=figure, html=html, console=console, progress=progress,
                                  rule=None if rule is None else str(rule), sysid=sysid)
        except NotScoredError as exc:
            console.print("[bold red]error:[/bold red]", escape(f"{log_file.name}: {exc}"), soft_wrap=True)
            if as_json:  # the script still gets its one object, saying why (scored: false)
                print_json(exc.summary)
            raise typer.Exit(EXIT_UNUSABLE)
        except (SkydriftError, ValueError, OSError) as exc:
            console.print("[red]error:[/red]", escape(str(exc)), soft_wrap=True)
            raise typer.Exit(EXIT_UNUSABLE)
        result = summary.pop("_result")
        data = summary.pop("_data")
        if as_json:
            print_json(summary)
        else:
            _print(console, summary, result, data, out)
        if fail_on_warning and result.warnings:
            raise typer.Exit(EXIT_WARNED)

    return None


def _sweep(console: Console, logs: list[Path], profile: Path, out: Path, *, fail_on_warning: bool, as_json: bool = False,
           **kw: Any) -> None:
    try:
        index = run_sweep(logs, profile, out, **kw)
    except SkydriftError as exc:
        console.print("[red]error:[/red]", escape(str(exc)), soft_wrap=True)
        raise typer.Exit(EXIT_UNUSABLE)
    if as_json:
        print_json(index)
    else:
        t = Table(title=f"skydrift analyze: {index['n_logs']} logs")
        for col in ("log", "status", "warnings", "first warning t_s", "outputs"):
            t.add_column(col, overflow="fold")  # file names are folded, never cut
        for e, label in zip(index["logs"], distinct_labels([e["log"] for e in index["logs"]])):
            first = e.get("first_warning_t_s")
            t.add_row(label, e["status"] if e["status"] == "ok" else f"{e['status']}: {e.get('reason', '')}",
                      "–" if e["n_warnings"] is None else str(e["n_warnings"]), "–" if first is None else f"{first:.2f}",
                      e["out"])
        Console().print(t)
    console.print(f"{index['n_scored']} scored, {index['n_warned']} warned, {index['n_unusable']} unusable; index in {out / 'index.json'}")
    if index["n_unusable"]:
        raise typer.Exit(EXIT_UNUSABLE)
    if fail_on_warning and index["n_warned"]:
        raise typer.Exit(EXIT_WARNED)


def _print(console: Console, summary: dict[str, Any], result: Any, data: Any, out: Path) -> None:
    out_console = Console()
    t = Table(title=f"skydrift analyze: {Path(summary['log']).name}")
    t.add_column("item", no_wrap=True)
    t.add_column("value", overflow="fold")  # file names are folded, never cut
    s = data.samples
    t.add_row("log", f"{data.kind} ({data.autopilot}), {len(s)} airborne samples, {s.covered_s:.1f} s, {summary['sample_rate_hz']:.1f} Hz")
    t.add_row("rule", rule_text(result) if result.rule == "default" else result.rule)
    if result.absent_groups:
        t.add_row("absent groups", ", ".join(result.absent_groups) + " (no streams in this log)")
    t.add_row("paper rule", f"T {result.threshold:.4g}, max SD " + ("–" if summary["max_sd"] is None else f"{summary['max_sd']:.4g}")
              + f", {len(result.paper_warnings)} warning(s)")
    t.add_row("warnings", str(len(result.warnings)))
    for w in result.warnings[:10]:
        extra = f", regime unseen: {', '.join(w.regime_unseen)}" if w.regime_unseen else ""
        t.add_row("", f"t = {w.t_s:.2f} s (boot {w.t_boot_s:.2f} s), group {w.group}: {w.decision_text()}{extra}")
    if len(result.warnings) > 10:
        t.add_row("", f"... {len(result.warnings) - 10} more in warnings.jsonl")
    skipped = skipped_text(data.stats)
    if skipped:
        t.add_row("skipped", skipped)
    for n in data.notes:
        t.add_row("note", n)
    t.add_row("outputs", str(out))
    out_console.print(t)
