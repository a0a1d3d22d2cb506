"""Compilation of the simulator's per-step kernels to machine code (numba).

The vehicle, estimator and controller steps and the closed loop that chains them are plain
Python functions on float64 arrays; ``kernel`` compiles each one with numba the first time it
is called and keeps the machine code in numba's on-disk cache (``cache=True``: the next
process loads it instead of compiling).  There is one implementation: with the environment
variable ``NUMBA_DISABLE_JIT=1`` numba hands back the function unchanged, and the same code
runs in the interpreter (slowly, but with the same results).

No ``fastmath``: LLVM then neither reorders nor fuses the floating-point operations, so a
kernel computes bit for bit what the interpreter computes for the same expression
(``+ - * /`` and ``sqrt`` are correctly rounded either way; ``sin``, ``cos``, ``exp``,
``atan2`` and ``pow`` are the C library's in both).  Division by zero raises
``ZeroDivisionError`` as in Python (numba's default ``error_model="python"``).
"""

from __future__ import annotations

from typing import Callable, TypeVar

from numba import njit

F = TypeVar("F", bound=Callable)


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba (nopython mode, cached on disk, no fast-math)."""
    return njit(cache=True)(fn)
