"""Subcommands of the ``skydrift`` CLI, one module each, each with ``register(app)``."""
