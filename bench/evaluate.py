"""Time the full (not quick) evaluation on the built-in simulator.

    python bench/evaluate.py [--out DIR] [--workers N] [--seed S] [--no-adaptive]

Prints run counts and the headline numbers, and ends with exactly one line
``full_evaluation_s=<float>`` (wall-clock seconds of simulate + calibrate + score
+ report). Target: <= 300 s on 2 cores.  ``--no-adaptive`` leaves the adaptive-attacker study
out (a reduced run for a loaded machine; the line then measures the rest only).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="output directory (default: a temporary one)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--progress", action="store_true", help="show progress bars")
    ap.add_argument("--no-adaptive", action="store_true", help="leave the adaptive-attacker study out (reduced run)")
    args = ap.parse_args()

    from skydrift.evaluation.protocol import build_protocol
    from skydrift.evaluation.report import write_report
    from skydrift.evaluation.adaptive import run_study as run_adaptive_study
    from skydrift.evaluation.runner import default_workers, run_protocol

    out = args.out or Path(tempfile.mkdtemp(prefix="skydrift-bench-eval-"))
    protocol = build_protocol(quick=False, seed=args.seed, n_adaptive_seeds=0 if args.no_adaptive else None)
    workers = args.workers or default_workers()
    print(f"runs={len(protocol)} workers={workers} out={out}", flush=True)
    t0 = time.perf_counter()
    result = run_protocol(protocol, workers=workers, progress=args.progress)
    if not args.no_adaptive:
        run_adaptive_study(result, protocol, workers=workers, progress=args.progress)
    t_runs = time.perf_counter() - t0
    summary = write_report(result, out)
    total = time.perf_counter() - t0
    print(f"simulate+calibrate+score_s={t_runs:.1f} report_s={total - t_runs:.1f}")
    sd = summary["detectors"]["stability_drift"]
    print(f"nominal_sd_mean={summary['nominal_sd']['mean']} nominal_sd_std={summary['nominal_sd']['std']}")
    for name, b in summary["detectors"].items():
        parts = [f"{name}: false_alarm_runs={b['false_alarm_runs']}/{b['nominal_runs']}"]
        for att, ab in b["attacks"].items():
            parts.append(f"{att} det={ab['detected']}/{ab['runs']} delay={ab['mean_delay_s']} lead={ab['mean_lead_time_s']}")
        print("  ".join(parts))
    print(f"threshold={sd.get('threshold')}")
    for name in ("stability_drift", "stability_drift_paper"):
        b = summary["detectors"].get(name, {})
        print(f"{name}: held-out nominal by regime (warned/runs): " + ", ".join(
            f"{r} {nb['false_alarm_runs']}/{nb['runs']}" for r, nb in b.get("nominal_by_scenario", {}).items()))
        e = b.get("earlier_than_every_baseline")
        if e:
            print(f"{name}: earlier than every baseline ({', '.join(e['baselines'])}) in {e['earlier_runs']}/{e['runs']} attack runs "
                  "(" + ", ".join(f"{a} {x['earlier_runs']}/{x['runs']}" for a, x in e["by_attack"].items()) + ")")
    for sc, by_rule in summary.get("adaptive_attacker", {}).get("table", {}).items():
        for rule, cell in by_rule.items():
            print(f"adaptive {sc} aware_of={rule}: " + "  ".join(
                f"{d}={c['max_hidden_error_m']} m ({c['warned_runs']}/{c['runs']} warned)" for d, c in cell.items()))
    sys.stdout.flush()
    print(f"full_evaluation_s={total:.2f}")


if __name__ == "__main__":
    main()
