"""``skydrift evaluate``: reproduce the paper's results and compare with baseline detectors.

Without ``--logs`` it runs the evaluation protocol on the built-in simulator;
with ``--logs DIR`` it scores recorded flights that carry sidecar JSON metadata (the
format of the PX4 SITL evaluation set). Either way it writes summary.md/.csv/.json,
runs.csv and figures to ``--out``. See docs/evaluation.md.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..errors import SkydriftError
from ..evaluation.logs import evaluate_logs
from ..evaluation.protocol import build_protocol
from ..evaluation.report import write_report
from ..evaluation.adaptive import run_study as run_adaptive_study
from ..evaluation.runner import dask_executor, run_protocol
from .choices import Rule
from .output import output_dir_problem, print_json

log = logging.getLogger(__name__)


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` subcommand to ``app``."""

    @app.command("evaluate")
    def evaluate(
        out: Path = typer.Option(Path("skydrift-out/evaluation"), "--out", "-o", help="Output directory."),
        quick: bool = typer.Option(False, "--quick", help="A small version (a few short runs) for tests."),
        logs: Optional[Path] = typer.Option(None, "--logs", help="Score recorded flights with sidecar JSON in this folder instead of simulating."),
        seed: int = typer.Option(0, "--seed", help="Protocol seed (every run's seed derives from it)."),
        workers: Optional[int] = typer.Option(None, "--workers", "-j", help="Worker processes (default: all cores)."),
        alpha: float = typer.Option(2.5, "--alpha", help="Threshold sensitivity T = mu + alpha*sigma (paper: 2.5)."),
        figures: bool = typer.Option(True, "--figures/--no-figures", help="Draw the PNG figures."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars."),
        dask: Optional[str] = typer.Option(None, "--dask", help="Run the simulations (with --logs: the reading and calibrations) on this Dask scheduler (address) instead of local processes; needs the 'dask' extra."),
        calibrate_from: Optional[Path] = typer.Option(None, "--calibrate-from", help="With --logs: calibrate on the nominal flights of this folder (default: leave-one-flight-out within --logs)."),
        rule: Rule = typer.Option(Rule.default, "--rule", help="Decision rule: default (specific evidence + CUSUM; the paper rule is scored beside it) or paper (eqs. 2-5 only)."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object on stdout (nothing else goes there)."),
    ) -> None:
        """Run the paper's protocol (or score --logs) with stability drift and the baselines."""
        console = Console(stderr=True)
        if not (alpha > 0 and math.isfinite(alpha)):
            console.print(f"[red]error:[/red] --alpha must be a finite number > 0 (T = mu + alpha sigma), got {alpha:g}")
            raise typer.Exit(2)
        if workers is not None and workers < 1:
            console.print(f"[red]error:[/red] --workers must be >= 1, got {workers}")
            raise typer.Exit(2)
        if calibrate_from is not None and logs is None:
            console.print("[red]error:[/red] --calibrate-from needs --logs")
            raise typer.Exit(2)
        if (problem := output_dir_problem(out)) is not None:
            console.print("[red]error:[/red]", escape(problem), soft_wrap=True)
            raise typer.Exit(2)
        rule = str(rule)
        try:
            if logs is not None:
                executor = dask_executor(dask) if dask else None
                try:
                    result = evaluate_logs(logs, alpha=alpha, progress=progress, workers=workers,
                                           calibrate_from=calibrate_from, rule=rule, executor=executor)
                finally:
                    if executor is not None:
                        executor.shutdown(wait=True)
            else:
                protocol = build_protocol(quick=quick, seed=seed)
                executor = None
                if dask:
                    executor = dask_executor(dask)
                try:
                    result = run_protocol(protocol, workers=workers, progress=progress, alpha=alpha, executor=executor, rule=rule)
                    run_adaptive_study(result, protocol, workers=workers, progress=progress, executor=executor)
                finally:
                    if executor is not None:
                        executor.shutdown(wait=True)
            summary = write_report(result, out, figures=figures)
        except (SkydriftError, FileNotFoundError, NotADirectoryError) as exc:
            console.print(f"[red]error:[/red] {escape(str(exc))}")
            raise typer.Exit(2)
        if as_json:
            print_json(summary)
        else:
            _print_summary(console, summary, out)

    return None


def _print_summary(console: Console, summary: dict, out: Path) -> None:
    def f(x, nd=2):
        return "–" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))

    table = Table(title=f"skydrift evaluation ({summary.get('source')})")
    for col in ("detector", "false-alarm runs", "imu_bias det.", "imu_bias lead (s)", "jitter det.", "jitter lead (s)"):
        table.add_column(col)
    for det, b in summary["detectors"].items():
        ib = b["attacks"].get("imu_bias", {})
        tj = b["attacks"].get("timing_jitter", {})
        table.add_row(
            det,
            f"{b['false_alarm_runs']}/{b['nominal_runs']}",
            f"{ib.get('detected', 0)}/{ib.get('runs', 0)}",
            f(ib.get("mean_lead_time_s")),
            f"{tj.get('detected', 0)}/{tj.get('runs', 0)}",
            f(tj.get("mean_lead_time_s")),
        )
    console.print(table)
    console.print(f"wrote {out}/summary.md, summary.csv, summary.json, runs.csv" + (" and figures" if summary.get("figures") else ""))
