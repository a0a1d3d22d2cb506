"""``skydrift warnings --nats URL [--follow]``: print the fleet's warnings, one JSON object per line.

A durable, acknowledged consumer (``--durable NAME``): started again under the same name it
prints every warning it had not printed yet, including those raised while it was down.
"""

from __future__ import annotations

import asyncio
import json
import sys
from typing import Optional

import typer

from .fleet_cli import FleetCli, nats_option


def warnings_command(
    nats_url: str = nats_option(),
    follow: bool = typer.Option(False, "--follow", "-f", help="Keep waiting for new warnings (until Ctrl-C / SIGTERM)."),
    durable: Optional[str] = typer.Option(None, "--durable", help="Durable consumer name: a restart under the same name resumes after the last warning printed (default skydrift-warnings, or skydrift-events with --events; one name reads one of them)."),
    events: bool = typer.Option(False, "--events", help="Print the fleet events (link lost, takeover, not scored, ...) instead of the warnings."),
    output: Optional[str] = typer.Option(None, "--jsonl", help="Append to this file instead of stdout."),
) -> None:
    """Print the fleet's warnings (JSON lines) from the durable warnings stream."""
    cli = FleetCli()
    console = cli.console
    if durable is not None and (not durable or not all(c.isalnum() or c in "-_" for c in durable)):
        cli.fail(f"--durable must be letters, digits, - and _, got {durable!r}")
    cli.check_outputs(("--jsonl", output))
    (consumer,) = cli.modules("consumer")  # lazy: the optional fleet extra
    try:
        out = open(output, "a") if output else sys.stdout
    except OSError as exc:
        cli.fail(f"--jsonl {output}: {exc.strerror or exc}")

    def _print(d: dict) -> None:
        out.write(json.dumps(d) + "\n")
        out.flush()

    class _Reader:
        """The reading as a fleet part: ``run`` until the stream is read (or ``stop``: a signal)."""

        def __init__(self) -> None:
            self._stop = asyncio.Event()

        def stop(self) -> None:
            self._stop.set()

        async def run(self) -> int:
            return await consumer.read_warnings(nats_url, _print, durable=durable, follow=follow, events=events, stop=self._stop)

    try:
        n = cli.run(_Reader())
    finally:
        if output:
            out.close()
    console.print(f"{n} {'event' if events else 'warning'}(s)")


def register(app: typer.Typer) -> None:
    """Add ``warnings`` to the CLI."""
    app.command("warnings")(warnings_command)
