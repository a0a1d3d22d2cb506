"""JSON-ready values: the one rule every output file, stream and page applies before writing JSON.

Strict JSON has no NaN or infinity, and the standard ``json`` module writes them as the
non-standard tokens ``NaN`` / ``Infinity`` (or refuses them with ``allow_nan=False``); there is no
hook for floats in its encoder, so the values are converted before it sees them.  Written here
because neither the standard library nor a small, common dependency maps non-finite floats to
null and numpy values to Python ones in one pass.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import PurePath
from typing import Any

import numpy as np


def json_ready(x: Any) -> Any:
    """``x`` as plain JSON values: NaN and infinities as None, numpy scalars and arrays as Python
    numbers and lists, tuples, deques and sets as lists, dict keys as strings, paths as strings,
    objects with ``to_dict`` through it; anything else unchanged (the caller's ``default=``)."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, float):  # numpy's float64 too
        return x if math.isfinite(x) else None
    if isinstance(x, int):
        return x
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, deque, set, frozenset)):
        return [json_ready(v) for v in x]
    if isinstance(x, (np.ndarray, np.generic)):
        return json_ready(x.tolist())
    if isinstance(x, PurePath):
        return str(x)
    if hasattr(x, "to_dict"):
        return json_ready(x.to_dict())
    return x
