"""``skydrift warnings --nats URL [--follow]``: print the fleet's warnings, one JSON object per line.

A durable, acknowledged consumer (``--durable NAME``): started again under the same name it
prints every warning it had not printed yet, including those raised while it was down.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from ..errors import SkydriftError
from . import EXIT_UNUSABLE
from .fleet_cli import FleetCli, nats_option


def warnings_command(
    nats_url: str = nats_option(),
    follow: bool = typer.Option(False, "--follow", "-f", help="Keep waiting for new warnings (until Ctrl-C / SIGTERM)."),
    durable: Optional[str] = typer.Option(None, "--durable", help="Durable consumer name: a restart under the same name resumes after the last warning printed (default skydrift-warnings, or skydrift-events with --events; one name reads one of them)."),
    events: bool = typer.Option(False, "--events", help="Print the fleet events (link lost, takeover, not scored, ...) instead of the warnings."),
    output: Optional[str] = typer.Option(None, "--jsonl", help="Append to this file instead of stdout."),
) -> None:
    """Print the fleet's warnings (JSON lines) from the durable warnings stream."""
    console = Console(stderr=True)
    if durable is not None and (not durable or not all(c.isalnum() or c in "-_" for c in durable)):
        console.print(f"[bold red]error:[/] --durable must be letters, digits, - and _, got {escape(durable)!r}")
        raise typer.Exit(EXIT_UNUSABLE)
    (consumer,) = FleetCli().modules("consumer")  # lazy: the optional fleet extra
    read_warnings = consumer.read_warnings
    out = open(output, "a") if output else sys.stdout

    def _print(d: dict) -> None:
        out.write(json.dumps(d) + "\n")
        out.flush()

    async def _main():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            loop.add_signal_handler(sig, stop.set)
        return await read_warnings(nats_url, _print, durable=durable, follow=follow, events=events, stop=stop)

    try:
        n = asyncio.run(_main())
    except SkydriftError as exc:
        console.print(f"[bold red]error:[/] {escape(str(exc))}")
        raise typer.Exit(EXIT_UNUSABLE)
    finally:
        if output:
            out.close()
    console.print(f"{n} {'event' if events else 'warning'}(s)")


def register(app: typer.Typer) -> None:
    """Add ``warnings`` to the CLI."""
    app.command("warnings")(warnings_command)
