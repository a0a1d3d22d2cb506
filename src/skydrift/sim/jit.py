"""Compilation of the simulator's per-step kernels to machine code (numba).

What runs every physics step or control cycle (``vehicle.advance_kernel``,
``estimator.predict_kernel``, ``controller.update_kernel`` with its mixer) is written as plain
Python functions on float64 state arrays; ``kernel`` compiles each one with numba the first
time it is called and keeps the machine code in numba's on-disk cache (``cache=True``: later
processes load it instead of compiling).  The closed loop that chains them and the 10-50 Hz
estimator corrections stay in the interpreter: compiled as well, a flight ran about 4x faster
again, but the first compile on a new machine took about 10 s of CPU instead of about 4.5 s,
more than ``skydrift demo``'s first run can spend (docs/simulator.md, "Speed").  There is one
implementation: with the
environment variable ``NUMBA_DISABLE_JIT=1`` numba hands back the functions unchanged, and the
same code runs in the interpreter (slower, with the same results).

No ``fastmath``: LLVM then neither reorders nor fuses the floating-point operations, so a
kernel computes bit for bit what the interpreter computes for the same expression
(``+ - * /`` and ``sqrt`` are correctly rounded either way; ``sin``, ``cos``, ``exp`` and
``pow`` are the C library's in both; ``tests/unit/sim/test_sim_jit.py`` checks it).
Division by zero raises ``ZeroDivisionError`` as in Python (numba's default ``error_model``).
"""

from __future__ import annotations

import logging
from typing import Callable, TypeVar

from numba import njit

F = TypeVar("F", bound=Callable)

_log = logging.getLogger(__name__)
_warned_no_cache = False


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba (nopython mode, cached on disk, no fast-math).

    Where numba finds no writable cache directory (the package's ``__pycache__``,
    ``NUMBA_CACHE_DIR`` or the user cache directory), the kernel is compiled in every process
    instead, and a warning says so once.
    """
    global _warned_no_cache
    try:
        return njit(cache=True)(fn)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        if not _warned_no_cache:
            _warned_no_cache = True
            _log.warning("skydrift.sim: no writable numba cache directory (%s); the simulator's steps are "
                         "compiled anew in each process (set NUMBA_CACHE_DIR to a writable directory)", exc)
        return njit(fn)
