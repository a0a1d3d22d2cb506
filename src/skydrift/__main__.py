"""``python -m skydrift``: the ``skydrift`` command."""

from .entry import main

main()
