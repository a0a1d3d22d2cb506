"""``skydrift info LOG [--profile P] [--json]``: what a flight log holds and whether a profile can score it.

Vehicle type and autopilot, the state stream and its rate (measured over every
state interval, as ``analyze`` and ``monitor`` judge it), the other streams
with their rates, the airborne stretches, the stretches not scored and why,
and — with ``--profile`` — whether that profile can score the log, and why not.
Exit status: 0 (the log can be read and, with ``--profile``, scored), 2 otherwise; a log with
nothing airborne is still described, with exit status 2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..alignment.logs import read_log
from ..errors import NoAirborneError, SkydriftError
from ..profile import VehicleProfile, frame_of
from ..jsonsafe import json_ready
from .analyze import EXIT_UNUSABLE, SYSID_HELP, scorable_reason


TABLE_ROWS = 10
"""The table shows this many scored and this many not-scored stretches, then how many more there are."""


def _rate(t_boot_s: np.ndarray) -> float:
    d = np.diff(np.asarray(t_boot_s, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    return float(len(d) / d.sum()) if d.size else float("nan")


def log_info(path: Path, profile_path: Path | None = None, sysid: int | None = None) -> dict[str, Any]:
    """The facts ``skydrift info`` prints, as a JSON-ready dict (raises ``SkydriftError``).

    A log with nothing airborne is still described (streams, rates, the stretches not scored);
    ``airborne_error`` then says why nothing can be scored.
    """
    airborne_error = None
    try:
        data = read_log(path, sysid=sysid)
    except NoAirborneError as exc:
        data, airborne_error = exc.data, str(exc)
    a = data.all_samples
    streams = {data.state_stream: data.state_rate_hz}
    for name, col in (("attitude", a.att_t_boot_s), ("imu", a.imu_t_boot_s)):
        fin = np.isfinite(col)
        if fin.any():
            streams[name] = _rate(np.unique(col[fin]))
    for name, col in (("motors", a.motors[:, 0]), ("rate setpoint", a.rate_sp_frd_rad_s[:, 0])):
        streams[name + " (fraction of samples)"] = float(np.isfinite(col).mean()) if len(col) else 0.0
    seg = data.samples.segment
    stretches = []
    if len(data.samples):
        s = data.samples
        starts = np.flatnonzero(np.concatenate(([True], seg[1:] != seg[:-1])))
        ends = np.concatenate((starts[1:], [len(s)])) - 1
        stretches = [{"from_t_s": float(s.t_s[i]), "to_t_s": float(s.t_s[j]), "from_boot_s": float(s.t_boot_s[i]),
                      "to_boot_s": float(s.t_boot_s[j])} for i, j in zip(starts, ends)]
    info: dict[str, Any] = {
        "log": str(path),
        "kind": data.kind,
        "autopilot": data.autopilot,
        "vehicle_type": data.vehicle_type,
        "vehicle": None if data.vehicle_type is None else frame_of(data.vehicle_type),
        "state_stream": data.state_stream,
        "state_rate_hz": data.state_rate_hz,
        "streams_hz": streams,
        "samples": len(a),
        "samples_airborne": len(data.samples),
        "airborne_rule": data.airborne_rule,
        "scored_segments": stretches,
        "not_scored": data.not_scored,
        "notes": data.notes,
        "airborne_error": airborne_error,
    }
    if profile_path is not None and airborne_error is not None:
        info.update(profile=str(profile_path), profile_can_score=False, profile_reason=airborne_error)
    elif profile_path is not None:
        prof = VehicleProfile.load(profile_path)
        reason = scorable_reason(prof, data)
        info["profile"] = str(profile_path)
        info["profile_can_score"] = reason is None
        info["profile_reason"] = reason
    return json_ready(info)


def register(app: typer.Typer) -> None:
    """Add the ``info`` subcommand to ``app``."""

    @app.command("info")
    def info_cmd(
        log_file: Path = typer.Argument(..., metavar="LOG", help="Flight log: .tlog, .ulg, .bin (optionally .xz)."),
        profile: Optional[Path] = typer.Option(None, "--profile", "-p", help="Say whether this profile can score the log."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
        sysid: Optional[int] = typer.Option(None, "--sysid", min=1, max=255, help=SYSID_HELP),
    ) -> None:
        """Say what a flight log holds: vehicle, autopilot, streams with rates, airborne stretches, scorability."""
        err = Console(stderr=True)
        try:
            info = log_info(log_file, profile, sysid)
        except (SkydriftError, ValueError, OSError) as exc:
            err.print("[red]error:[/red]", escape(str(exc)), soft_wrap=True)
            raise typer.Exit(EXIT_UNUSABLE)
        if as_json:
            typer.echo(json.dumps(info, indent=2))
        else:
            t = Table(title=f"skydrift info: {log_file.name}")
            t.add_column("item", no_wrap=True)
            t.add_column("value", overflow="fold")  # file names are folded, never cut
            t.add_row("log", f"{info['kind']} ({info['autopilot']})")
            t.add_row("vehicle", f"{info['vehicle'] or 'unknown'}" + (f" (MAV_TYPE {info['vehicle_type']})" if info["vehicle_type"] is not None else ""))
            for k, v in info["streams_hz"].items():
                t.add_row("stream", f"{k}: " + ("-" if v is None else (f"{v:.2f}" if "fraction" in k else f"{v:.1f} Hz")))
            t.add_row("samples", f"{info['samples']} aligned, {info['samples_airborne']} airborne and scored")
            t.add_row("airborne rule", info["airborne_rule"])
            scored, skipped = info["scored_segments"], info["not_scored"]
            for st in scored[:TABLE_ROWS]:
                t.add_row("scored", f"t {st['from_t_s']:.1f}-{st['to_t_s']:.1f} s (boot {st['from_boot_s']:.1f}-{st['to_boot_s']:.1f} s)")
            if len(scored) > TABLE_ROWS:
                t.add_row("scored", f"... {len(scored) - TABLE_ROWS} more in --json")
            for ns in skipped[:TABLE_ROWS]:
                t.add_row("not scored", f"t {ns['from']:.1f}-{ns['to']:.1f} s: {ns['reason']}")
            if len(skipped) > TABLE_ROWS:
                t.add_row("not scored", f"... {len(skipped) - TABLE_ROWS} more in --json")
            for n in info["notes"]:
                t.add_row("note", n)
            if info["airborne_error"]:
                t.add_row("airborne", f"[bold red]nothing airborne: {escape(info['airborne_error'])}[/]")
            if profile is not None:
                t.add_row("profile", "can score this log" if info["profile_can_score"] else f"[bold red]{info['profile_reason']}[/]")
            Console().print(t)
        if info["airborne_error"] or (profile is not None and not info["profile_can_score"]):
            raise typer.Exit(EXIT_UNUSABLE)
