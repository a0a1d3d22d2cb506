"""One module per ``skydrift`` subcommand (each exposes ``register(app)``) and the exit statuses they share."""

EXIT_OK = 0
"""Ran, nothing to report."""
EXIT_WARNED = 1
"""Ran and warned, with ``--fail-on-warning``."""
EXIT_UNUSABLE = 2
"""The input cannot be used (unreadable log, bad profile, a log the profile cannot score)."""
EXIT_INTERNAL = 3
"""Internal error (a crash): never 1, which scripts read as "warned"."""
EXIT_BROKEN_PIPE = 141
"""The reader of the output went away (``skydrift ... | head``): 128 + SIGPIPE, what a shell
reports for a process that SIGPIPE ended."""
EXIT_INTERRUPTED = 130
"""A batch command stopped by Ctrl-C: 128 + SIGINT, what a shell reports for an interrupted process."""
