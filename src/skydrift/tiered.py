"""Which form of the detector kernel scores a batch: compiled, or the same source interpreted.

numba compiles ``kernel.run`` (with ``step`` and everything it calls) on its first call and keeps
the machine code in its cache (``__pycache__`` beside ``kernel.py``).  That first compile costs
10-15 s of CPU on a 2-core machine; a compiled transition then costs about 1 µs against about
80-150 µs interpreted.  A short job on a machine whose cache is cold -- the first ``skydrift demo``
after installing scores some 36 000 transitions -- finishes sooner interpreted than compiled.

So the batch path is tiered, by the rule of the ski-rental problem: while neither the cache nor
this process holds the compiled ``run``, a batch runs interpreted as long as the transitions
scored interpreted in this process, this batch's included, stay below ``BREAK_EVEN_TRANSITIONS``
(about one compile's worth of interpreted work); the batch that would pass it, and every one
after, runs compiled (compiled once, then cached for every later process).  Whatever the job,
this costs at most about twice what the better of the two choices made in hindsight would have.  Both forms are the same source with the same IEEE 754 operations
(no fastmath), so they give the same numbers, bit for bit (the tests check it); which one ran
changes only the time taken.

The streaming path (``StabilityDriftDetector.update``) always runs compiled: it scores one
sample at a time for as long as a vehicle flies, where 150 µs per sample would not keep up.

``SKYDRIFT_KERNEL`` overrides the choice: ``compiled``, ``interpreted`` or ``auto`` (default).
"""

from __future__ import annotations

import importlib.util
import logging
import os
import sys
from types import ModuleType

from . import kernel

log = logging.getLogger(__name__)

BREAK_EVEN_TRANSITIONS = 75_000
"""Transitions scored interpreted before the kernel is compiled: the compile's cost (measured 10-15 s
of CPU on the project's 2-core machine) over the interpreted cost of a transition (80-200 µs)."""

MODES = ("auto", "compiled", "interpreted")
ENV = "SKYDRIFT_KERNEL"

_interpreted_transitions = 0
_twin: ModuleType | None = None


def mode() -> str:
    """The tiering mode from ``SKYDRIFT_KERNEL`` (``auto`` when unset); an unknown value is an error."""
    value = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if value not in MODES:
        raise ValueError(f"{ENV}={value!r}: expected one of {', '.join(MODES)}")
    return value


def interpreted_kernel() -> ModuleType:
    """``kernel.py`` executed again as a separate module with its functions left as plain Python.

    Its functions call one another through that module's globals, so nothing in it triggers a
    compile.  Loaded once per process.
    """
    global _twin
    if _twin is None:
        name = kernel.__name__ + "_interpreted"
        spec = importlib.util.spec_from_file_location(name, kernel.__file__)
        if spec is None or spec.loader is None:  # pragma: no cover - the file is part of the package
            raise ImportError(f"cannot load {kernel.__file__} a second time")
        twin = importlib.util.module_from_spec(spec)
        twin.__dict__["_INTERPRETED"] = True  # read by kernel.py's first lines
        spec.loader.exec_module(twin)
        sys.modules[name] = twin
        _twin = twin
    return _twin


def compiled_ready(name: str = "run") -> bool:
    """True when the compiled ``kernel.<name>`` (``run``: the batch path, ``step``: the streaming one)
    costs no compile: already compiled in this process, or numba's cache holds it for the current
    ``kernel.py``.

    The cache is read through numba's own index loader (``_load_index`` of the dispatcher's cache
    file, numba 0.5x-0.6x: an empty index means absent or stale); numba has no public call for it.
    Should that internal change, this answers True -- compile, as without tiering.
    """
    run = getattr(kernel, name)
    if not hasattr(run, "signatures"):  # NUMBA_DISABLE_JIT: the function is already the plain one
        return True
    if run.signatures:
        return True
    try:
        return bool(run._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - numba internals changed: fall back to compiling
        log.debug("numba's cache index could not be read; the detector kernel will be compiled", exc_info=True)
        return True


def batch_kernel(n_transitions: int) -> ModuleType:
    """The module (``kernel`` or its interpreted twin) whose ``run`` scores the next ``n_transitions``.

    Counts the transitions it hands to the interpreted form (``auto`` mode).
    """
    global _interpreted_transitions
    m = mode()
    if m == "compiled":
        return kernel
    if m == "interpreted":
        return interpreted_kernel()
    n = max(0, int(n_transitions))
    # a batch's size is known before it runs: one that would take the interpreted work past the
    # break-even is compiled at once (else one long log on a cold cache would run interpreted whole)
    if compiled_ready() or _interpreted_transitions + n >= BREAK_EVEN_TRANSITIONS:
        return kernel
    _interpreted_transitions += n
    return interpreted_kernel()


def interpreted_transitions() -> int:
    """Transitions this process has scored with the interpreted form in ``auto`` mode."""
    return _interpreted_transitions
