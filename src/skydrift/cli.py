"""The ``skydrift`` command line: one entry point, one module per subcommand.

Each module in ``skydrift.commands`` exposes ``register(app)``; this file only
assembles them, so adding a subcommand never touches another one.
"""

from __future__ import annotations

import importlib
import logging

import typer
from rich.console import Console
from typer.core import TyperGroup

from . import __version__
from .commands import EXIT_INTERNAL

COMMAND_MODULES = ("simulate", "demo", "calibrate", "analyze", "monitor", "evaluate", "info", "ingest", "worker", "warnings")
log = logging.getLogger(__name__)


# The click exception base behind typer's usage errors, found without importing click: recent typer
# releases carry their own copy of click (and do not install the click package).
_CLICK_EXCEPTION = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


class _Group(TyperGroup):
    """Exit status 3 for an internal error (a crash), never 1 ("warned" for ``--fail-on-warning``)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (typer.Exit, typer.Abort, _CLICK_EXCEPTION, SystemExit, KeyboardInterrupt):
            raise
        except Exception as exc:  # noqa: BLE001 - the one place that turns a crash into its exit status
            log.debug("internal error", exc_info=True)
            Console(stderr=True).print(f"[bold red]internal error[/] {type(exc).__name__}: {exc} "
                                       "(a bug in skydrift; run with --verbose for the traceback)")
            if logging.getLogger().isEnabledFor(logging.INFO):
                Console(stderr=True).print_exception()
            raise typer.Exit(EXIT_INTERNAL) from exc


app = typer.Typer(
    cls=_Group,
    name="skydrift",
    help="Early warning of slow degradation attacks on multicopters (stability drift).",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"skydrift {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version and exit."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log details (skipped messages, fits) to stderr."),
) -> None:
    """skydrift: stability-drift early warning from standard telemetry (MAVLink, PX4 ULog)."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


for _name in COMMAND_MODULES:
    try:
        _mod = importlib.import_module(f"skydrift.commands.{_name}")
    except ModuleNotFoundError as exc:  # a subcommand not built yet must not break the others
        if exc.name != f"skydrift.commands.{_name}":
            raise
        continue
    _mod.register(app)


def main() -> None:
    """Console-script entry point."""
    app()
