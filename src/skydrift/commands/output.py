"""What the commands print for scripts: one strict JSON object on stdout (``--json``)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _strict(x: Any) -> Any:
    """Non-finite floats become null; numpy scalars, paths and enums become plain JSON values."""
    if isinstance(x, dict):
        return {str(k): _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    if isinstance(x, np.generic):
        return _strict(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    return x


def print_json(obj: Any) -> None:
    """Write ``obj`` as one line of strict JSON to stdout (the only thing a ``--json`` run prints there)."""
    sys.stdout.write(json.dumps(_strict(obj), default=str, allow_nan=False) + "\n")
    sys.stdout.flush()
