"""``skydrift worker --nats URL --profiles DIR``: score the vehicles of the fleet shards this worker holds.

Fleet mode (``pip install 'skydrift[fleet]'``): see ``skydrift.fleet.worker`` and docs/scaling.md.
The scoring is the ``skydrift monitor`` pipeline; warnings, events and per-vehicle status go to
the broker's JetStream streams.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import SkydriftError
from .fleet_cli import FleetCli, nats_option, write_stats


def worker_command(
    nats_url: str = nats_option(),
    profiles_dir: Path = typer.Option(..., "--profiles", help="Directory of profiles: <sysid>.json, else default.json, else its only profile."),
    name: Optional[str] = typer.Option(None, "--name", help="Worker id (letters, digits, - and _; default host-pid)."),
    lease_ttl_s: float = typer.Option(2.0, "--lease-ttl", help="Shard lease expiry (s): a dead worker's shards are taken over after about this."),
    link_timeout_s: float = typer.Option(2.0, "--link-timeout", help="No frame from a vehicle for this long is reported as link loss (s)."),
    airborne_only: bool = typer.Option(True, "--airborne-only/--all-samples", help="Score only airborne samples, as `skydrift monitor` and `analyze` do (default)."),
    status_period_s: float = typer.Option(1.0, "--status-period", help="Publish each vehicle's status this often (s)."),
    duration_s: float = typer.Option(0.0, "--run-time", "--duration", help="Stop after running this long (s); 0 = until Ctrl-C / SIGTERM (--duration: the same, as monitor names it --run-time)."),
    journal: Optional[Path] = typer.Option(None, "--journal", help="Append each warning the broker acknowledged to this JSON-lines file."),
    wait_config_s: float = typer.Option(30.0, "--wait-config", help="How long to wait for an ingest to declare the fleet's shards (s) before giving up (exit 2): start the ingest first, or give a worker started ahead of it more time."),
    stats_json: Optional[Path] = typer.Option(None, "--stats-json", help="Write the worker statistics (samples per vehicle, latency, leases) to this JSON file."),
) -> None:
    """Score the vehicles of the fleet shards this worker holds; publish warnings and status to the broker."""
    cli = FleetCli()
    console, fail = cli.console, cli.fail
    if not lease_ttl_s >= 0.5:
        fail(f"--lease-ttl must be at least 0.5 s, got {lease_ttl_s}")
    if not wait_config_s > 0:
        fail(f"--wait-config must be > 0 s, got {wait_config_s}")
    cli.check_outputs(("--journal", journal), ("--stats-json", stats_json))
    prof, wk = cli.modules("profiles", "worker")
    try:
        pset = prof.ProfileSet(profiles_dir)
        job = wk.Worker(nats_url, pset, name=name, lease_ttl_s=lease_ttl_s, airborne_only=airborne_only,
                        link_timeout_s=link_timeout_s, status_period_s=status_period_s, journal=journal)
    except SkydriftError as exc:
        fail(str(exc))

    st = cli.run(job, banner=lambda: console.print(f"skydrift worker {job.name}: scoring fleet shards from {nats_url} "
                                                   f"with the profiles of {profiles_dir}"), duration_s=duration_s,
                 wait_config_s=wait_config_s)
    scored = sum(1 for n in st["samples"].values() if n)
    replayed = f" (and {st['replayed_batches']} replayed to warm up taken-over vehicles)" if st["replayed_batches"] else ""
    console.print(f"done: {st['batches']} batches scored{replayed}, {scored} vehicle(s) scored, "
                  f"{st['warnings_published']} warning(s) published, {st['takeovers']} takeover(s), "
                  f"{st['fenced_batches']} batch(es) dropped after a lease ended")
    write_stats(stats_json, st)


def register(app: typer.Typer) -> None:
    """Add ``worker`` to the CLI."""
    app.command("worker")(worker_command)
