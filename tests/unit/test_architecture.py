"""Architecture contracts: the pipeline's stages import only what lies below them, and no cycles.

The contracts are in pyproject.toml (``[tool.importlinter]``); this runs ``lint-imports`` on
this checkout's source and fails with its report when one is broken.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _lint_imports() -> list[str]:
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.fail("import-linter is not installed (it is in the 'test' extra)")
    return [exe]


def test_import_contracts_hold():
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    res = subprocess.run(_lint_imports() + ["--config", str(REPO / "pyproject.toml"), "--no-cache"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "BROKEN" not in res.stdout and res.stdout.count("KEPT") >= 2


def test_a_stage_importing_a_later_stage_breaks_the_contract(tmp_path):
    """The contract is not vacuous: a copy of the source where telemetry imports the detector fails."""
    src = tmp_path / "src"
    shutil.copytree(REPO / "src" / "skydrift", src / "skydrift", ignore=shutil.ignore_patterns("__pycache__"))
    bad = src / "skydrift" / "telemetry" / "files.py"
    bad.write_text(bad.read_text() + "\nfrom ..detector import StabilityDriftDetector  # noqa\n")
    env = dict(os.environ, PYTHONPATH=str(src))
    res = subprocess.run(_lint_imports() + ["--config", str(REPO / "pyproject.toml"), "--no-cache"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode != 0 and "BROKEN" in res.stdout
    assert "skydrift.telemetry.files -> skydrift.detector" in res.stdout
