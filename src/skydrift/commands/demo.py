"""``skydrift demo``: the embedded default — simulate, calibrate, attack, detect.

No drone and no data needed: the built-in simulator flies nominal missions to
calibrate on, then the same mission under a slow attack; the detector's warning is
compared with the moment the flight visibly degraded (ground truth).
"""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..demo import CALIBRATION_S, run_demo
from ..evaluation.metrics import InstabilityDefinition
from ..report.timeline import rule_text
from . import EXIT_UNUSABLE
from .choices import Attack, Scenario
from .output import output_dir_problem


def register(app: typer.Typer) -> None:
    """Add the ``demo`` subcommand to ``app``."""

    @app.command("demo")
    def demo_cmd(
        out: Path = typer.Option(Path("skydrift-out/demo"), "--out", "-o", help="Output folder."),
        scenario: Scenario = typer.Option(Scenario.square, "--scenario", help="Mission."),
        attack: Attack = typer.Option(Attack("imu-bias"), "--attack", help="Attack or fault of the registry (imu-bias: accelerometer ramp), or none."),
        seed: int = typer.Option(0, "--seed", help="Seed of the attacked flight."),
        n_calibration: int = typer.Option(4, "--calibration-flights", min=1, help="Nominal flights to calibrate on."),
        onset_s: float = typer.Option(20.0, "--onset", help="Attack onset (s after mission start)."),
        instability_m: float = typer.Option(1.0, "--instability-m", help="Visible instability: true tracking error above this (m); above the simulator's nominal excursions (square: up to ~0.6 m)."),
        plot: bool = typer.Option(True, "--plot/--no-plot", help="Write demo.png."),
    ) -> None:
        """Simulate a square mission under IMU bias drift and show when skydrift warned (no drone needed)."""

        console = Console()
        err = Console(stderr=True)
        problems = [f"--onset must be a finite number of seconds >= 0, got {onset_s}" if not (math.isfinite(onset_s) and onset_s >= 0) else "",
                    f"--instability-m must be a finite distance > 0 m, got {instability_m}" if not (math.isfinite(instability_m) and instability_m > 0) else "",
                    f"--seed must be >= 0, got {seed}" if seed < 0 else "",
                    output_dir_problem(out) or ""]
        for p in filter(None, problems):
            err.print(f"[red]error:[/red] {p}")
        if any(problems):
            raise typer.Exit(EXIT_UNUSABLE)
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(), console=err, transient=True) as bar:
            tasks: dict[str, int] = {}

            def progress(stage: str, frac: float) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=1.0)
                bar.update(tasks[stage], completed=min(1.0, frac))

            res = run_demo(out, scenario=str(scenario), attack=str(attack), seed=seed, n_calibration=n_calibration, onset_s=onset_s,
                           instability=InstabilityDefinition(f"track_{instability_m:g}m", "tracking_error_m", instability_m),
                           plot=plot, progress=progress)

        def fmt(x: float, unit: str = "s") -> str:
            return f"{x:.2f} {unit}" if math.isfinite(x) else "—"

        p = res.profile
        t = Table(title=f"skydrift demo — {scenario} mission, {attack} attack, seed {seed}", show_header=False)
        paper = f"SD mean {p.mu_sd:.3f}, std {p.sigma_sd:.3f}, T = {p.threshold:.3f} (alpha {p.alpha:g}), persistence {p.min_duration_s:.1f} s"
        t.add_row("calibrated on", f"{n_calibration} nominal flights of {CALIBRATION_S:g} s")
        t.add_row("warning rule", rule_text(res.result))
        if res.result.rule != "paper":
            paper += f"; scored beside it: {len(res.result.paper_warnings)} warning(s)"
        t.add_row("paper rule", paper)
        t.add_row("attack onset", fmt(res.onset_s))
        t.add_row("early warning", fmt(res.warning_t_s) + (f"  ({res.warning_decision}, dominant: {res.warning_dominant})"
                                                            if res.warning_dominant else "  (none)"))
        t.add_row("visible instability", fmt(res.instability_t_s) + f"  ({res.instability_definition})")
        t.add_row("detection delay", fmt(res.detection_delay_s))
        t.add_row("lead time", fmt(res.lead_time_s))
        t.add_row("tracking error at warning", fmt(res.tracking_error_at_warning_m, "m"))
        console.print(t)
        if math.isfinite(res.lead_time_s):
            verdict = "before" if res.lead_time_s > 0 else "after"
            console.print(f"The warning came [bold]{abs(res.lead_time_s):.1f} s {verdict}[/] the flight visibly degraded.")
        elif attack != "none" and not math.isfinite(res.warning_t_s):
            console.print("[yellow]No warning was raised for this attack.[/]")
        for name, path in res.files.items():
            console.print(f"  {name:9s} {path}")
