"""Architecture contracts: the pipeline's stages import only what lies below them, and no cycles.

The contracts are in pyproject.toml (``[tool.importlinter]``); this runs ``lint-imports`` on
this checkout's source and fails with its report when one is broken.
"""

from __future__ import annotations

import ast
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


def _unexplained_function_imports(source: str) -> list[int]:
    """Line numbers of ``import`` statements inside a function that no comment explains.

    Explained: a comment on the statement's line or on the line above it (within the same
    block of imports), or the enclosing function's docstring naming the import (html.py's
    ``_load_bokeh`` says why it imports bokeh late).
    """
    lines = source.splitlines()
    bad = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        doc = (ast.get_docstring(fn) or "").lower()
        for node in ast.walk(fn):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            k = node.lineno - 1
            # walk up through the block of imports (and blank lines) this one belongs to
            explained = "#" in lines[k] or "import" in doc
            j = k - 1
            while not explained and j >= 0 and (lines[j].strip().startswith(("import ", "from ", "#")) or not lines[j].strip()):
                explained = lines[j].strip().startswith("#") or "#" in lines[j]
                j -= 1
            if not explained:
                bad.append(node.lineno)
    return bad


def test_imports_inside_functions_say_why():
    """Imports stay at module top unless a comment says why (start-up cost, an optional extra, workers only)."""
    offenders = []
    for path in sorted((REPO / "src" / "skydrift").rglob("*.py")):
        for line in _unexplained_function_imports(path.read_text()):
            offenders.append(f"{path.relative_to(REPO)}:{line}")
    assert not offenders, "imports inside functions without a comment saying why:\n" + "\n".join(offenders)


def test_the_function_import_check_finds_an_unexplained_import():
    code = ("import os\n\n\ndef f():\n    \"\"\"Nothing said.\"\"\"\n    import json\n    return json\n\n\n"
            "def g():\n    import gzip  # optional: only for .gz output\n    return gzip\n")
    assert _unexplained_function_imports(code) == [6]
