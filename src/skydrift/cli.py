"""The ``skydrift`` command line: one entry point, one module per subcommand.

Each module in ``skydrift.commands`` exposes ``register(app)``; this file only
assembles them, so adding a subcommand never touches another one.
"""

from __future__ import annotations

import importlib
import logging
import os
import sys

import typer
from rich.console import Console
from typer.core import TyperGroup

from . import __version__
from .commands import EXIT_BROKEN_PIPE, EXIT_INTERNAL, EXIT_INTERRUPTED

COMMAND_MODULES = ("simulate", "demo", "calibrate", "analyze", "monitor", "evaluate", "info", "ingest", "worker", "warnings")
log = logging.getLogger(__name__)


# The click exception base behind typer's usage errors, found without importing click: recent typer
# releases carry their own copy of click (and do not install the click package).
_CLICK_EXCEPTION = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


class _Group(TyperGroup):
    """Exit status 3 for an internal error (a crash), never 1 ("warned" for ``--fail-on-warning``);
    141 when the output's reader went away."""

    def invoke(self, ctx):
        try:
            try:
                return super().invoke(ctx)
            finally:
                # what is still buffered goes out here, so that a reader gone away shows below and
                # not in click's exit path (which would exit 1, "warned")
                sys.stdout.flush()
        except BrokenPipeError:
            # The reader went away (``skydrift ... | head``): not a bug.  As Python's documentation
            # of SIGPIPE advises, stdout goes to devnull so that the flush at exit does not fail again.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(EXIT_BROKEN_PIPE) from None
        except SystemExit as exc:
            # rich's own answer to a broken pipe (typer prints the help with it): stdout pointed at
            # devnull, then SystemExit(1), which would read as "warned"; skydrift itself never
            # raises SystemExit
            if exc.code == 1 and _stdout_is_devnull():
                raise typer.Exit(EXIT_BROKEN_PIPE) from None
            raise
        except KeyboardInterrupt:
            # Ctrl-C in a batch command (the monitor and the fleet parts stop cleanly on their own,
            # exit 0): said, and the shell's status for an interrupt; outputs are written at the end,
            # so nothing half-written is left
            Console(stderr=True).print("[yellow]interrupted[/] (Ctrl-C): stopped, nothing more written")
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except (typer.Exit, typer.Abort, _CLICK_EXCEPTION, SystemExit):
            raise
        except Exception as exc:  # noqa: BLE001 - the one place that turns a crash into its exit status
            log.debug("internal error", exc_info=True)
            Console(stderr=True).print(f"[bold red]internal error[/] {type(exc).__name__}: {exc} "
                                       "(a bug in skydrift; run with --verbose for the traceback)")
            if logging.getLogger().isEnabledFor(logging.INFO):
                Console(stderr=True).print_exception()
            raise typer.Exit(EXIT_INTERNAL) from exc


def _stdout_is_devnull() -> bool:
    try:
        out, null = os.fstat(sys.stdout.fileno()), os.stat(os.devnull)
    except (OSError, ValueError):
        return False
    return (out.st_dev, out.st_ino) == (null.st_dev, null.st_ino)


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


PIPE_COLUMNS = "140"
"""Table width when the output is not a terminal (rich's default there is 80 columns, which truncates
the wider tables to ``stabil…`` and wraps sentences); ``COLUMNS`` set by the user wins."""


def main() -> None:
    """Console-script entry point."""
    if not (sys.stdout.isatty() or sys.stderr.isatty()):
        os.environ.setdefault("COLUMNS", PIPE_COLUMNS)
    app()
