"""What the fleet commands (``ingest``, ``worker``, ``warnings``) share: the ``--nats`` option, the lazy
import of the optional extra, errors as exit status 2, and running a fleet part until a signal.

The fleet modules are imported only when a fleet command runs: fleet mode is an optional extra
(``pip install 'skydrift[fleet]'``: nats-py, msgpack) and the other commands must not need it.
"""

from __future__ import annotations

import asyncio
import importlib
import json
import signal
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

from ..errors import SkydriftError
from . import EXIT_UNUSABLE
from .output import writable_file_problem

NATS_HELP = "NATS server URL (JetStream enabled), e.g. nats://127.0.0.1:4222."
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def nats_option() -> Any:
    """The required ``--nats URL`` option of every fleet command."""
    return typer.Option(..., "--nats", help=NATS_HELP)


class FleetCli:
    """One fleet command's console (stderr), its errors and its run."""

    def __init__(self) -> None:
        self.console = Console(stderr=True)

    def fail(self, text: str) -> NoReturn:
        """Print the error and exit with ``EXIT_UNUSABLE``."""
        self.console.print(f"[bold red]error:[/] {escape(text)}")
        raise typer.Exit(EXIT_UNUSABLE)

    def check_outputs(self, *options: tuple[str, Path | str | None]) -> None:
        """Fail now (exit 2) on an output file that cannot be written: (option, path) pairs."""
        for opt, path in options:
            if (problem := writable_file_problem(opt, path)) is not None:
                self.fail(problem)

    def modules(self, *names: str) -> list[ModuleType]:
        """``skydrift.fleet.<name>`` for each name; a missing extra is a clear error, not a traceback."""
        try:
            return [importlib.import_module(f"skydrift.fleet.{n}") for n in names]
        except ModuleNotFoundError as exc:
            self.fail(f"fleet mode needs the optional extra: pip install 'skydrift[fleet]' ({exc.name} is missing)")

    def run(self, job, *, banner: Callable[[], None] | None = None, **run_kw):
        """``await job.run(**run_kw)`` in a new event loop, SIGINT / SIGTERM / SIGHUP calling ``job.stop``
        (a clean end); ``banner`` prints once the handlers are in place.  Returns what ``run`` returns."""

        async def _main():
            loop = asyncio.get_running_loop()
            for sig in STOP_SIGNALS:
                loop.add_signal_handler(sig, job.stop)
            if banner is not None:
                banner()
            return await job.run(**run_kw)

        try:
            return asyncio.run(_main())
        except SkydriftError as exc:
            self.fail(str(exc))


def write_stats(path: Path | None, data: dict) -> None:
    """Write ``--stats-json`` (parents created); nothing when no path was given."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=str))
