"""Benchmark: `analyze` (read + align + detect, no figure) against parsing the same log alone.

For every real log in ../shared/data (missing ones are skipped): the time of
``read_log`` + ``StabilityDriftDetector.run`` against the time pymavlink (tlog,
DataFlash) or pyulog (ULog) needs just to parse the file, iterating over all of
its messages.  Best of ``--repeat`` runs each (at least 7 for files under 1.5 MB).  The profile used for detection is
calibrated beforehand (not timed).  Ends with ``worst_ratio_vs_parse=<float>``.

    python bench/logs.py [--repeat 2] [--limit N]
"""

from __future__ import annotations

import argparse
import io
import logging
import lzma
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
SHARED = Path(os.environ.get("SKYDRIFT_SHARED", REPO.parent / "shared")) / "data"


def parse_only(path: Path) -> int:
    """Parse the whole file with the reference library; returns the message count."""
    name = path.name.lower()
    if name.endswith(".ulg") or name.endswith(".ulg.xz"):
        from pyulog import ULog

        src = io.BytesIO(lzma.decompress(path.read_bytes())) if name.endswith(".xz") else str(path)
        u = ULog(src)
        return sum(len(d.data["timestamp"]) for d in u.data_list)
    import contextlib

    from pymavlink import mavutil

    with contextlib.redirect_stderr(io.StringIO()):
        m = mavutil.mavlink_connection(str(path))
        n = 0
        while m.recv_match() is not None:
            n += 1
    return n


def analyze_only(path: Path, profile) -> int:
    from skydrift.detector import StabilityDriftDetector
    from skydrift.alignment.logs import read_log

    data = read_log(path)
    result = StabilityDriftDetector(profile, check_rate=False).run(data.samples)
    return len(result.sd)


def best_pair(fa, fb, repeat: int) -> tuple[float, float]:
    """Best times of ``fa`` and ``fb``, run alternately so that load on the machine hits both alike."""
    ta, tb = [], []
    for _ in range(repeat):
        for fn, acc in ((fa, ta), (fb, tb)):
            t0 = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t0)
    return min(ta), min(tb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="at most this many logs (quick look)")
    args = ap.parse_args()
    logging.disable(logging.WARNING)

    from skydrift.calibration import calibrate
    from skydrift.alignment.logs import read_log

    logs = sorted(SHARED.glob("px4sitl/*.tlog")) + sorted(SHARED.glob("px4sitl/*.ulg.xz"))
    for pat in ("real/*/*.tlog", "real/*/*.ulg", "real/*/*.BIN", "real/*/*.bin"):
        logs += sorted(SHARED.glob(pat))
    if args.limit:
        logs = logs[: args.limit]
    if not logs:
        print(f"no logs under {SHARED}: nothing to time")
        print("worst_ratio_vs_parse=nan")
        return
    print(f"{'log':44s} {'kind':9s} {'parse s':>8s} {'analyze s':>9s} {'ratio':>6s} {'samples':>7s}")
    worst = 0.0
    total_p = total_a = 0.0
    profiles: dict = {}
    for p in logs:
        try:
            d = read_log(p)
        except Exception as exc:  # report, do not time, an unusable log
            print(f"{p.name:44s} unusable: {exc}")
            continue
        key = (d.kind, round(d.sample_rate_hz))
        if key not in profiles:
            try:
                profiles[key] = calibrate([d.samples])
            except Exception:
                profiles[key] = next(iter(profiles.values()), None)
        prof = profiles[key]
        if prof is None:
            print(f"{p.name:44s} no profile could be calibrated; skipped")
            continue
        # small files take tens of ms: more repeats so that the machine's noise does not decide the ratio
        rep = args.repeat if p.stat().st_size > 1_500_000 else max(args.repeat, 7)
        tp, ta = best_pair(lambda: parse_only(p), lambda: analyze_only(p, prof), rep)
        ratio = ta / tp
        worst = max(worst, ratio)
        total_p += tp
        total_a += ta
        print(f"{p.name:44s} {d.kind:9s} {tp:8.3f} {ta:9.3f} {ratio:6.2f} {len(d.samples):7d}")
    print(f"{'total':44s} {'':9s} {total_p:8.3f} {total_a:9.3f} {total_a / max(total_p, 1e-9):6.2f}")
    print(f"worst_ratio_vs_parse={worst:.3f}")


if __name__ == "__main__":
    main()
