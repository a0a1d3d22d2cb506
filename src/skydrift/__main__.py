"""``python -m skydrift``: the ``skydrift`` command."""

from .cli import main

main()
