"""``skydrift worker --nats URL --profiles DIR``: score the vehicles of the fleet shards this worker holds.

Fleet mode (``pip install 'skydrift[fleet]'``): see ``skydrift.fleet.worker`` and docs/scaling.md.
The scoring is the ``skydrift monitor`` pipeline; warnings, events and per-vehicle status go to
the broker's JetStream streams.
"""

from __future__ import annotations

import asyncio
import json
import signal
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from ..errors import SkydriftError
from . import EXIT_UNUSABLE


def _fleet_modules():
    # Lazy: fleet mode is an optional extra (nats-py, msgpack); the other commands must not need it.
    try:
        from ..fleet import profiles, worker
    except ModuleNotFoundError as exc:
        raise SkydriftError(f"fleet mode needs the optional extra: pip install 'skydrift[fleet]' ({exc.name} is missing)") from exc
    return profiles, worker


def worker_command(
    nats_url: str = typer.Option(..., "--nats", help="NATS server URL (JetStream enabled), e.g. nats://127.0.0.1:4222."),
    profiles_dir: Path = typer.Option(..., "--profiles", help="Directory of profiles: <sysid>.json, else default.json, else its only profile."),
    name: Optional[str] = typer.Option(None, "--name", help="Worker id (letters, digits, - and _; default host-pid)."),
    lease_ttl_s: float = typer.Option(2.0, "--lease-ttl", help="Shard lease expiry (s): a dead worker's shards are taken over after about this."),
    link_timeout_s: float = typer.Option(2.0, "--link-timeout", help="No frame from a vehicle for this long is reported as link loss (s)."),
    airborne_only: bool = typer.Option(True, "--airborne-only/--all-samples", help="Score only airborne samples, as `skydrift monitor` and `analyze` do (default)."),
    status_period_s: float = typer.Option(1.0, "--status-period", help="Publish each vehicle's status this often (s)."),
    duration_s: float = typer.Option(0.0, "--duration", help="Stop after this long (s); 0 = until Ctrl-C / SIGTERM."),
    journal: Optional[Path] = typer.Option(None, "--journal", help="Append each warning the broker acknowledged to this JSON-lines file."),
    stats_json: Optional[Path] = typer.Option(None, "--stats-json", help="Write the worker statistics (samples per vehicle, latency, leases) to this JSON file."),
) -> None:
    """Score the vehicles of the fleet shards this worker holds; publish warnings and status to the broker."""
    console = Console(stderr=True)

    def fail(text: str) -> None:
        console.print(f"[bold red]error:[/] {escape(text)}")
        raise typer.Exit(EXIT_UNUSABLE)

    if not lease_ttl_s >= 0.5:
        fail(f"--lease-ttl must be at least 0.5 s, got {lease_ttl_s}")
    try:
        prof, wk = _fleet_modules()
        pset = prof.ProfileSet(profiles_dir)
        job = wk.Worker(nats_url, pset, name=name, lease_ttl_s=lease_ttl_s, airborne_only=airborne_only,
                        link_timeout_s=link_timeout_s, status_period_s=status_period_s, journal=journal)
    except SkydriftError as exc:
        fail(str(exc))

    async def _main():
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            loop.add_signal_handler(sig, job.stop)
        console.print(f"skydrift worker {job.name}: scoring fleet shards from {nats_url} with the profiles of {profiles_dir}")
        return await job.run(duration_s=duration_s)

    try:
        st = asyncio.run(_main())
    except SkydriftError as exc:
        fail(str(exc))
    console.print(f"done: {st['batches']} batches, {st['frames']} frames, {len(st['samples'])} vehicle(s), "
                  f"{st['warnings_published']} warning(s) published, {st['takeovers']} takeover(s), "
                  f"{st['fenced_batches']} batch(es) dropped after a lease ended")
    if stats_json is not None:
        stats_json.parent.mkdir(parents=True, exist_ok=True)
        stats_json.write_text(json.dumps(st, indent=2, default=str))


def register(app: typer.Typer) -> None:
    """Add ``worker`` to the CLI."""
    app.command("worker")(worker_command)
