"""What the commands print for scripts (one strict JSON object on stdout, ``--json``), and the
checks of the paths they read and write, made before any work."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from ..jsonsafe import json_ready


def print_json(obj: Any) -> None:
    """Write ``obj`` as one line of strict JSON to stdout (the only thing a ``--json`` run prints there)."""
    sys.stdout.write(json.dumps(json_ready(obj), default=str, allow_nan=False) + "\n")
    sys.stdout.flush()


def output_dir_problem(out: Path) -> str | None:
    """Why ``out`` cannot be an output directory (it is an existing file), else None: checked before any work."""
    return f"--out {out}: exists and is not a directory" if out.exists() and not out.is_dir() else None


def output_file_problem(out: Path) -> str | None:
    """Why ``out`` cannot be an output file (it is a directory), else None: checked before any work."""
    return f"--out {out}: is a directory; give the file to write, e.g. {out / 'profile.json'}" if out.is_dir() else None


def writable_file_problem(option: str, path: Path | str | None) -> str | None:
    """Why ``path`` cannot be written as the file of ``option`` (a directory, under a file, or in
    a folder this user may not write), else None; creates nothing.  ``-`` (stdout) and None pass.
    Checked before a session starts, not when the first vehicle is heard or at its end."""
    if path is None or str(path) == "-":
        return None
    p = Path(path)
    if p.is_dir():
        return f"{option} {p}: is a directory; give the file to write"
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"{option} {p}: {parent} is a file, not a folder"
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        return f"{option} {p}: no permission to write there"
    return None


def distinct_labels(paths: list[str | Path]) -> list[str]:
    """Short labels for files in a table: the file name, with as many parent folders as it takes
    to tell apart files of the same name (``nom1/flight.tlog``, ``nom2/flight.tlog``)."""
    parts = [Path(p).parts or (str(p),) for p in paths]
    depth = [1] * len(parts)
    while True:
        labels = ["/".join(pp[-d:]) for pp, d in zip(parts, depth)]
        clash = {lab for lab in labels if labels.count(lab) > 1}
        grow = [i for i, lab in enumerate(labels) if lab in clash and depth[i] < len(parts[i])]
        if not grow:
            return labels
        for i in grow:
            depth[i] += 1


def profile_file_problem(path: Path) -> str | None:
    """Why ``path`` cannot be read as a profile (missing, or a directory), else None."""
    if path.is_dir():
        return f"profile {path} is a directory; give the profile file (e.g. {path / 'profile.json'})"
    if not path.is_file():
        return f"profile {path} does not exist (create one with `skydrift calibrate`)"
    return None


SKIP_COUNTERS = ("bad_data", "skipped_bytes", "duplicates", "out_of_order", "non_finite", "gaps", "clock_resets",
                 "stale_control", "stale_state", "decode_errors", "truncated_tail_bytes", "logger_dropouts",
                 "file_corruption")
"""The reader's counts of what it skipped or broke on (``LogData.stats``), as the consoles show them."""


def skipped_text(stats: dict[str, Any]) -> str:
    """``"stale_state=31, gaps=1"``: the reader's non-zero skip counts by name ("" when none)."""
    return ", ".join(f"{k}={stats[k]}" for k in SKIP_COUNTERS if stats.get(k))

