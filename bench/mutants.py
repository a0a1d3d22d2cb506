"""Mutation bench: mutmut over the equations (model, drift, frames, detector, calibration).

mutmut 3 (``pip install -e .[mutation]``) changes one operator, constant or call at a time in
the modules named in ``[tool.mutmut]`` of pyproject.toml and runs the tests named there that
cover the changed function; a mutant no test notices "survives".  The run happens in a
temporary copy of the checkout (mutmut writes its ``mutants/`` tree next to the sources), so
the working tree is left as it was; ``--keep DIR`` copies the ``mutants/`` results there.

The survivors are printed (name and diff with ``--show-survivors``); docs/mutation.md lists
the ones that are equivalent (no test can tell them apart) and why.

    python bench/mutants.py [--max-children N] [--keep DIR] [--show-survivors]

The last lines are ``total= killed= survived= timeouts=`` and then
``mutants_killed_pct=X`` (killed and timed-out mutants over all that were tested).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COPY = ("src", "tests", "pyproject.toml")


def _mutmut() -> list[str]:
    exe = Path(sys.executable).with_name("mutmut")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("mutmut")
    if found is None:
        sys.exit("mutmut is not installed: pip install -e .[mutation]")
    return [found]


def _copy_tree(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", "mutants", "*.egg-info")
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore)
        else:
            shutil.copy2(src, dst / name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--keep", type=Path, default=None, help="copy mutmut's results (mutants/) here")
    ap.add_argument("--show-survivors", action="store_true", help="print the diff of every survivor")
    args = ap.parse_args()
    mutmut = _mutmut()
    # a TERM ends the run like ^C: mutmut is stopped and the temporary copy removed
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="skydrift-mutants-") as tmp:
        work = Path(tmp)
        _copy_tree(work)
        env = dict(os.environ)
        # the copy's sources, not an installed (or editable) skydrift; no shared data (the
        # selected tests do not need it, and it keeps the run the same on every machine)
        env["PYTHONPATH"] = str(work / "src")
        env.pop("SKYDRIFT_SHARED", None)
        env.setdefault("MPLBACKEND", "Agg")
        run = subprocess.run([*mutmut, "run", "--max-children", str(args.max_children)], cwd=work, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tail = [ln for ln in run.stdout.replace("\r", "\n").splitlines() if ln.strip()][-5:]
        if run.returncode != 0:
            print("\n".join(tail))
            sys.exit(f"mutmut run failed (exit {run.returncode})")
        subprocess.run([*mutmut, "export-cicd-stats"], cwd=work, env=env, check=True, stdout=subprocess.DEVNULL)
        stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
        res = subprocess.run([*mutmut, "results"], cwd=work, env=env, check=True, stdout=subprocess.PIPE, text=True)
        survivors = [ln.strip().rsplit(":", 1)[0] for ln in res.stdout.splitlines() if ln.strip().endswith(": survived")]
        others = [ln.strip() for ln in res.stdout.splitlines()
                  if ln.strip() and not ln.strip().endswith((": survived", ": killed"))]
        for name in survivors:
            if args.show_survivors:
                diff = subprocess.run([*mutmut, "show", name], cwd=work, env=env, stdout=subprocess.PIPE, text=True)
                print(diff.stdout.rstrip())
            else:
                print(f"survived: {name}")
        for line in others:
            print(f"not killed: {line}")
        if args.keep is not None:
            shutil.copytree(work / "mutants", args.keep, dirs_exist_ok=True)
    total = int(stats.get("total", 0))
    killed = int(stats.get("killed", 0))
    survived = int(stats.get("survived", 0))
    timeouts = int(stats.get("timeout", 0))
    skipped = int(stats.get("skipped", 0))
    no_tests = int(stats.get("no_tests", 0))
    tested = total - skipped
    pct = 100.0 * (killed + timeouts) / tested if tested > 0 else float("nan")
    print(f"mutmut: {stats} in {time.monotonic() - t0:.0f} s ({args.max_children} children)")
    print(f"total={total} killed={killed} survived={survived} timeouts={timeouts} no_tests={no_tests}")
    print(f"mutants_killed_pct={pct:.1f}")


if __name__ == "__main__":
    main()
