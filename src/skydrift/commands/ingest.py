"""``skydrift ingest ENDPOINT... --nats URL``: MAVLink links in, per-shard frame batches to the fleet broker.

Fleet mode (``pip install 'skydrift[fleet]'``): see ``skydrift.fleet.ingest`` and docs/scaling.md.
The ingest never sends anything on the links (read-only) and decodes nothing: it forwards the
frames the monitor uses, with their vehicles and arrival times, on ``skydrift.frames.<shard>.batch``
(the worker checks every CRC; see ``skydrift.fleet.ingest`` for what is checked where).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from ..errors import SkydriftError, TelemetryError
from ..telemetry.signing import load_signing_key
from .fleet_cli import FleetCli, nats_option, write_stats

_DEFAULT_RCVBUF = 8 << 20


def ingest_command(
    endpoints: list[str] = typer.Argument(..., metavar="ENDPOINT...", help="MAVLink connection(s): udpin:0.0.0.0:14550, tcp:HOST:PORT, /dev/ttyUSB0,57600."),
    nats_url: str = nats_option(),
    shards: int = typer.Option(16, "--shards", help="Shards of the fleet (fixed per fleet; every ingest must agree)."),
    batch_ms: float = typer.Option(20.0, "--batch-ms", help="Publish the frames of each shard's vehicles this often (ms): the latency added."),
    frames_storage: str = typer.Option("file", "--frames-storage", help="Broker storage of the frame stream: file (survives a broker restart) or memory."),
    frames_max_age_s: float = typer.Option(120.0, "--frames-max-age", help="How long the broker keeps frames (s): the longest a worker may lag."),
    rcvbuf: int = typer.Option(_DEFAULT_RCVBUF, "--rcvbuf", help="UDP socket receive buffer to ask for (bytes)."),
    baud: int = typer.Option(57600, "--baud", help="Serial baud rate (bit/s) for a device without ',BAUD'."),
    reuse_port: bool = typer.Option(False, "--reuse-port", help="Share a udpin port another socket holds (SO_REUSEPORT); by default binding a taken port is an error."),
    signing_key: Optional[Path] = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file: only validly signed frames are forwarded."),
    duration_s: float = typer.Option(0.0, "--run-time", "--duration", help="Stop after running this long (s); 0 = until Ctrl-C / SIGTERM (--duration: the same, as monitor names it --run-time)."),
    exit_on_idle_s: float = typer.Option(0.0, "--exit-on-idle", help="Stop after this long without any frame, once frames came (s); 0 = keep waiting."),
    stats_json: Optional[Path] = typer.Option(None, "--stats-json", help="Write the ingest statistics to this JSON file."),
) -> None:
    """Publish the MAVLink frames of one or more links to a fleet broker (NATS JetStream), one subject per vehicle."""
    cli = FleetCli()
    console, fail = cli.console, cli.fail
    if frames_storage not in ("file", "memory"):
        fail(f"--frames-storage must be file or memory, got {frames_storage!r}")
    if not batch_ms > 0:
        fail(f"--batch-ms must be positive, got {batch_ms}")
    cli.check_outputs(("--stats-json", stats_json))
    broker, ing = cli.modules("broker", "ingest")
    key = None
    if signing_key is not None:
        try:
            key = load_signing_key(signing_key)
        except TelemetryError as exc:
            fail(str(exc))
    links = []
    try:
        for ep in endpoints:
            links.append(ing.open_link(ep, baud=baud, rcvbuf_bytes=rcvbuf, signing_key=key, reuse_port=reuse_port))
    except TelemetryError as exc:
        for lk in links:
            lk.close()
        fail(str(exc))
    settings = broker.StreamSettings(frames_max_age_s=frames_max_age_s, frames_storage=frames_storage)
    try:
        job = ing.Ingest(links, nats_url, n_shards=shards, batch_s=batch_ms / 1e3, settings=settings)
    except SkydriftError as exc:
        for lk in links:
            lk.close()
        fail(str(exc))
    job.on_link_error = lambda ep, exc: console.print(f"[yellow]link error[/] {escape(ep)}: {escape(str(exc))}; retrying")

    def _banner() -> None:
        for lk in links:
            where = f" (bound to {lk.local_address[0]}:{lk.local_address[1]})" if lk.local_address else ""
            console.print(f"skydrift ingest: reading {lk.endpoint}{where}")
        console.print(f"publishing to {nats_url} ({shards} shards, batches every {batch_ms:g} ms)")

    st = cli.run(job, banner=_banner, duration_s=duration_s, exit_on_idle_s=exit_on_idle_s)
    console.print(f"done: {st.datagrams} datagram(s) + {st.frames} stream frames of {len(st.vehicles)} vehicle(s) in {st.batches} batches "
                  f"({st.bytes_published} bytes), {st.dropped_batches} batch(es) not published, {st.link_errors} link error(s)")
    write_stats(stats_json, {"ingest": st.to_dict(), "links": [lk.stats.to_dict() for lk in links]})


def register(app: typer.Typer) -> None:
    """Add ``ingest`` to the CLI."""
    app.command("ingest")(ingest_command)
