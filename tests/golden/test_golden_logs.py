"""Golden tests: the readers' output on the small licensed logs of tests/data equals the recorded one."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from golden_common import GOLDEN, LOGS, summarize  # noqa: E402


def _close(a, b, path=""):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            assert math.isnan(a) and math.isnan(b), path
        else:
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9), path
    else:
        assert a == b, path


@pytest.mark.parametrize("name", LOGS)
def test_reader_output_matches_golden(name):
    expected = json.loads((GOLDEN / (name.split(".")[0] + ".json")).read_text())
    got = json.loads(json.dumps(summarize(name)))
    _close(got, expected, name)
