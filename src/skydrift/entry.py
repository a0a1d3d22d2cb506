"""The ``skydrift`` console script: the command line, started so that a Ctrl-C while it loads
(a few seconds on a cold machine: numpy, numba, scipy, matplotlib) ends it as an interrupt, with
exit status 130 and one line, not a traceback.  Nothing heavy is imported here."""

from __future__ import annotations

import sys

from .commands import EXIT_INTERRUPTED  # the exit statuses only: light


def main() -> None:
    """Console-script entry point: ``skydrift.cli.main`` once it is loaded."""
    try:
        from .cli import main as cli_main  # the command line's import is what takes the time
    except KeyboardInterrupt:
        sys.stderr.write("interrupted (Ctrl-C) while starting: nothing done\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
    try:
        cli_main()
    except KeyboardInterrupt:  # between the commands' own handling and the exit
        sys.stderr.write("interrupted (Ctrl-C)\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
