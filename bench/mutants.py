"""Mutation bench: mutmut over the equations (model, drift, frames, detector, calibration, kernel).

mutmut 3 (``pip install -e .[mutation]``) changes one operator, constant or call at a time in
the modules named in ``[tool.mutmut]`` of pyproject.toml and runs the tests named there that
cover the changed function; a mutant no test notices "survives".  The run happens in a
temporary copy of the checkout (mutmut writes its ``mutants/`` tree next to the sources), so
the working tree is left as it was; ``--keep DIR`` copies the ``mutants/`` results there.

The survivors are printed (name and diff with ``--show-survivors``); docs/mutation.md lists
the ones that are equivalent (no test can tell them apart) and why.

A full run is a few thousand mutants.  ``--sample N`` tests a seeded random sample of N of
them instead (the figures then say ``sampled=N of M``: an estimate of the whole, within
about ±100/sqrt(N) %).  ``--work DIR`` works in DIR instead of a temporary copy and keeps
it: a second run there reuses the mutants generated and the test coverage collected (mutmut
regenerates what changed).

    python bench/mutants.py [--max-children N] [--sample N] [--seed 0] [--module NAME ...] [--work DIR] [--keep DIR]
                            [--show-survivors]

``--module NAME`` (repeatable, with ``--sample``) draws the sample from the mutants of those
modules only (``skydrift.NAME``), to measure one part of the equations.

The last lines are ``total= killed= survived= timeouts=`` and then
``mutants_killed_pct=X`` (killed and timed-out mutants over all that were tested).
"""

from __future__ import annotations

import argparse
import json
import contextlib
import os
import random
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
    """The checkout's sources, tests and pyproject into ``dst`` (times kept: mutmut compares them)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", "mutants", "*.egg-info")
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore, dirs_exist_ok=True)
        else:
            shutil.copy2(src, dst / name)


def _mutant_names(work: Path) -> list[str]:
    """Every mutant mutmut generated (from its .meta files)."""
    names = []
    for meta in sorted((work / "mutants").rglob("*.meta")):
        names += sorted(json.loads(meta.read_text()).get("exit_code_by_key", {}))
    return names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--keep", type=Path, default=None, help="copy mutmut's results (mutants/) here")
    ap.add_argument("--show-survivors", action="store_true", help="print the diff of every survivor")
    ap.add_argument("--sample", type=int, default=0, help="test a seeded random sample of this many mutants (0 = all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None, help="work (and stay) in this directory")
    ap.add_argument("--module", action="append", default=[],
                    help="sample only the mutants of this module of skydrift (e.g. evidence; repeatable)")
    args = ap.parse_args()
    mutmut = _mutmut()
    # a TERM ends the run like ^C: mutmut is stopped and the temporary copy removed
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        if args.work is None:
            work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="skydrift-mutants-")))
        else:
            work = args.work.resolve()
            work.mkdir(parents=True, exist_ok=True)
        _copy_tree(work)
        env = dict(os.environ)
        # the copy's sources, not an installed (or editable) skydrift; no shared data (the
        # selected tests do not need it, and it keeps the run the same on every machine)
        env["PYTHONPATH"] = str(work / "src")
        env.pop("SKYDRIFT_SHARED", None)
        env.setdefault("MPLBACKEND", "Agg")
        # the compiled kernel runs as plain Python: mutmut turns each function into a trampoline that
        # picks the mutant at call time, which numba cannot compile (and a compiled caller would never
        # call the mutants)
        env["NUMBA_DISABLE_JIT"] = "1"
        run_cmd = [*mutmut, "run", "--max-children", str(args.max_children)]
        sampled: list[str] | None = None
        if args.sample > 0:
            # generate every mutant and collect the coverage, testing just one mutant (mutmut wants
            # its filter to match something), then sample
            gen = subprocess.run([*run_cmd, "skydrift.frames.x_quat_conjugate__mutmut_1"], cwd=work, env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if gen.returncode != 0:
                print(gen.stdout[-2000:])
                sys.exit(f"mutmut (generating mutants) failed (exit {gen.returncode})")
            every = _mutant_names(work)
            if args.module:
                every = [m for m in every if any(m.startswith(f"skydrift.{mod}.") for mod in args.module)]
                if not every:
                    sys.exit(f"no mutants in module(s) {', '.join(args.module)}")
            sampled = sorted(random.Random(args.seed).sample(every, min(args.sample, len(every))))
            run_cmd += sampled
        run = subprocess.run(run_cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tail = [ln for ln in run.stdout.replace("\r", "\n").splitlines() if ln.strip()][-5:]
        if run.returncode != 0:
            print("\n".join(tail))
            sys.exit(f"mutmut run failed (exit {run.returncode})")
        res = subprocess.run([*mutmut, "results", "--all", "true"], cwd=work, env=env, check=True, stdout=subprocess.PIPE,
                             text=True)
        status = {}
        for ln in res.stdout.splitlines():
            if ":" in ln.strip():
                name, st = ln.strip().rsplit(":", 1)
                status[name.strip()] = st.strip()
        if sampled is not None:
            status = {k: v for k, v in status.items() if k in set(sampled)}
        counts: dict[str, int] = {}
        for v in status.values():
            counts[v] = counts.get(v, 0) + 1
        for name, st in sorted(status.items()):
            if st == "killed":
                continue
            if args.show_survivors and st == "survived":
                diff = subprocess.run([*mutmut, "show", name], cwd=work, env=env, stdout=subprocess.PIPE, text=True)
                print(diff.stdout.rstrip())
            else:
                print(f"{st}: {name}")
        if args.keep is not None:
            shutil.copytree(work / "mutants", args.keep, dirs_exist_ok=True)
        n_all = len(_mutant_names(work))
    total = len(status)
    killed = counts.get("killed", 0)
    survived = counts.get("survived", 0)
    timeouts = counts.get("timeout", 0)
    skipped = counts.get("skipped", 0)
    no_tests = counts.get("no tests", 0)
    other = total - killed - survived - timeouts - skipped - no_tests
    tested = total - skipped
    pct = 100.0 * (killed + timeouts) / tested if tested > 0 else float("nan")
    scope = f"sampled={total} of {n_all}" if sampled is not None else f"all {n_all}"
    print(f"mutmut: {scope} mutants, {counts} in {time.monotonic() - t0:.0f} s ({args.max_children} children)")
    print(f"total={total} killed={killed} survived={survived} timeouts={timeouts} no_tests={no_tests} other={other}")
    print(f"mutants_killed_pct={pct:.1f}")


if __name__ == "__main__":
    main()
