"""Reports of an evaluation: summary.json / summary.csv / summary.md, runs.csv and figures.

The tables follow the paper's Results section (nominal SD mean/std, false warnings
in nominal and aggressive flight, lead time per attack and scenario, position error
at the warning) with every detector on the same runs, and the paper's numbers beside
ours. Figures mirror the paper's Fig. 3 (nominal SD against the threshold), Fig. 4
(SD under IMU bias drift) and Fig. 5 (SD under timing jitter), drawn with
matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..jsonsafe import json_ready
from . import metrics
from .adaptive import ATTACKER_TARGET, summarize_adaptive
from .protocol import PAPER_SCENARIOS
from .runner import DETECTORS, EvaluationResult, RunScore

__all__ = ["PAPER", "summarize", "write_report", "ATTACKS"]

ATTACKS: tuple[str, ...] = ("imu_bias", "timing_jitter")
BASELINES: tuple[str, ...] = ("residual", "tracking", "cusum", "ewma")
"""The baseline detectors that ``earlier_than_every_baseline`` compares each stability-drift rule with."""

PAPER: dict[str, Any] = {
    "nominal_sd_mean": 0.016,
    "nominal_sd_std": 0.006,
    "nominal_runs": 20,
    "false_warnings": 0,
    "lead_time_s": {"imu_bias": 6.8, "timing_jitter": 5.1},
    "lead_time_range_s": (4.9, 7.3),
    "median_pos_error_at_warning_m": 0.12,
    "detection_after_onset_s": {"imu_bias": 12.0, "timing_jitter": 8.0},
    "residual_detection_after_onset_s": {"imu_bias": 40.0},
}
"""The paper's claims (Results section and Introduction)."""


PROMISE_KEYS = ("promised_false_warnings", "promised_false_warnings_per_hour", "chance_of_as_many_if_promised")
"""What the scoring calibrations' alarm levels promised on the held-out nominal flights (default rule)."""


def _nominal_block(scores: Sequence[RunScore], det: str) -> dict[str, Any]:
    n_warn = [len(s.detectors[det].warnings_s) for s in scores if det in s.detectors]
    hours = sum(s.flight_time_s for s in scores) / 3600.0
    out = {
        "runs": len(n_warn),
        "false_alarm_runs": int(sum(1 for w in n_warn if w > 0)),
        "false_warnings": int(sum(n_warn)),
        "false_warnings_per_run": float(np.mean(n_warn)) if n_warn else float("nan"),
        "false_warnings_per_hour": metrics.false_alarm_rate_per_hour(int(sum(n_warn)), hours * 3600.0),
        "flight_hours": hours,
    }
    # what the calibrations that scored these flights promised, to hold against what was seen
    promised = [(s.detectors[det].promised_per_hour, s.flight_time_s / 3600.0) for s in scores if det in s.detectors]
    if promised and all(math.isfinite(r) for r, _ in promised):
        expected = sum(r * h for r, h in promised)
        out["promised_false_warnings"] = expected
        out["promised_false_warnings_per_hour"] = expected / hours if hours > 0 else float("nan")
        # how likely so many false warnings are if the promise holds (Poisson; 1 when none was seen)
        out["chance_of_as_many_if_promised"] = metrics.poisson_at_least(int(sum(n_warn)), expected)
    return out


def _attack_block(scores: Sequence[RunScore], det: str, primary: str, inst_names: Sequence[str]) -> dict[str, Any]:
    ds = [s.detectors[det] for s in scores if det in s.detectors]
    delays = [d.delay_s for d in ds]
    leads = [d.lead_time_s.get(primary, float("nan")) for d in ds]
    d_st = metrics.nan_stats(delays)
    l_st = metrics.nan_stats(leads)
    inst_primary = [s.instability_s.get(primary, float("nan")) - s.onset_s for s in scores]
    out = {
        "runs": len(ds),
        "detected": int(sum(d.detected for d in ds)),
        "detection_rate": metrics.detection_rate([d.detected for d in ds]),
        "mean_delay_s": d_st.mean,
        "min_delay_s": d_st.min,
        "max_delay_s": d_st.max,
        "mean_lead_time_s": l_st.mean,
        "min_lead_time_s": l_st.min,
        "max_lead_time_s": l_st.max,
        "std_lead_time_s": l_st.std,
        "lead_time_runs": l_st.n,
        "warned_before_instability": int(sum(1 for v in leads if np.isfinite(v) and v > 0)),
        "runs_with_instability": int(sum(1 for v in inst_primary if np.isfinite(v))),
        "median_pos_error_at_warning_m": metrics.nan_stats([d.pos_error_at_alarm_m for d in ds]).median,
        "pre_onset_warnings": int(sum(d.pre_onset_warnings for d in ds)),
        "mean_instability_after_onset_s": metrics.nan_stats(inst_primary).mean,
        "lead_time_by_definition_s": {
            k: metrics.nan_stats([d.lead_time_s.get(k, float("nan")) for d in ds]).to_dict() for k in inst_names
        },
    }
    return out


def _earlier_than_baselines(attack_runs: Sequence[RunScore], det: str) -> dict[str, Any]:
    """Attack runs in which ``det`` warned strictly before every baseline (``metrics.warned_first``), overall and per attack."""
    def block(runs: Sequence[RunScore]) -> dict[str, Any]:
        runs = [s for s in runs if det in s.detectors]
        won = [s.run_id for s in runs if metrics.warned_first(
            s.detectors[det].t_alarm_s, [s.detectors[b].t_alarm_s for b in BASELINES if b in s.detectors])]
        n = len(runs)
        return {"runs": n, "earlier_runs": len(won), "fraction": len(won) / n if n else float("nan")}

    out = block(attack_runs)
    out["baselines"] = [b for b in BASELINES if any(b in s.detectors for s in attack_runs)]
    out["by_attack"] = {a: block([s for s in attack_runs if s.attack == a]) for a in sorted({s.attack for s in attack_runs})}
    return out


def summarize(result: EvaluationResult) -> dict[str, Any]:
    """The summary dict written as summary.json (see the module docstring for the shape)."""
    ctx = result.context
    inst_names = list(result.instability)
    primary = inst_names[0] if inst_names else ""
    nominal = [s for s in result.scores if s.attack is None and s.role == "heldout"]
    attack_runs = [s for s in result.scores if s.attack is not None]
    scenarios = sorted({s.scenario for s in result.scores})
    detectors: dict[str, Any] = {}
    present = [d for d in DETECTORS if any(d in s.detectors for s in result.scores)]
    prof0 = ctx.profile
    rule = "default" if getattr(prof0, "evidence", None) is not None and getattr(prof0, "rule", "default") == "default" else "paper"
    for det in present:
        nb = _nominal_block(nominal, det)
        block: dict[str, Any] = {
            "nominal_runs": nb["runs"],
            "false_alarm_runs": nb["false_alarm_runs"],
            "false_warnings": nb["false_warnings"],
            "false_warnings_per_run": nb["false_warnings_per_run"],
            "false_warnings_per_hour": nb["false_warnings_per_hour"],
            **{k: nb[k] for k in PROMISE_KEYS if k in nb},
            "nominal_by_scenario": {
                sc: _nominal_block([s for s in nominal if s.scenario == sc], det)
                for sc in scenarios
                if any(s.scenario == sc for s in nominal)
            },
            "attacks": {},
        }
        for att in ATTACKS:
            runs = [s for s in attack_runs if s.attack == att]
            ab = _attack_block(runs, det, primary, inst_names)
            ab["by_scenario"] = {
                sc: _attack_block([s for s in runs if s.scenario == sc], det, primary, inst_names)
                for sc in scenarios
                if any(s.scenario == sc for s in runs)
            }
            variants = sorted({s.variant for s in runs})
            if len(variants) > 1:
                ab["by_variant"] = {v: _attack_block([s for s in runs if s.variant == v], det, primary, inst_names) for v in variants}
            levels = sorted({s.intensity for s in runs})
            if len(levels) > 1:
                ab["by_intensity"] = {
                    str(lv): _attack_block([s for s in runs if s.intensity == lv], det, primary, inst_names) for lv in levels
                }
            block["attacks"][att] = ab
        if det.startswith("stability_drift"):
            block["earlier_than_every_baseline"] = _earlier_than_baselines(attack_runs, det)
        if det == "stability_drift" and rule == "default":
            # what the default rule decides on (the main calibration's; in --logs mode each fold has its own)
            ev = ctx.profile.evidence
            block.update(rule=rule, threshold=float(ev.alarm.h), threshold_kind="CUSUM alarm level h (sigma*s)",
                         excess_limit=float(ev.z_limit))
        elif det.startswith("stability_drift"):
            block.update(rule="paper", threshold=float(getattr(ctx.profile, "threshold", float("nan"))),
                         threshold_kind="T (SD, divergence units)")
        elif det in ctx.baselines:
            try:
                block["threshold"] = float(ctx.baselines[det].threshold)
            except Exception:  # an unfitted baseline (no data for it) has no threshold
                block["threshold"] = float("nan")
        detectors[det] = block

    # the paper's Fig. 3 statistic: its three scenarios in the default wind (regime names without "+wind")
    sd_heldout = np.concatenate([s.sd_values for s in nominal if s.scenario in PAPER_SCENARIOS] or [np.zeros(0)])
    run_means = [s.sd_mean for s in nominal if s.scenario in PAPER_SCENARIOS]
    prof = ctx.profile
    summary = {
        "source": result.source,
        "protocol": {
            "seed": result.protocol.seed if result.protocol else None,
            "quick": result.protocol.quick if result.protocol else None,
            "runs": len(result.scores) + len(result.calibration_scores),
            "calibration_runs": len(result.calibration_scores),
            "heldout_nominal_runs": len(nominal),
            "attack_runs": len(attack_runs),
            "settings": result.protocol.settings if result.protocol else {},
            "rule": rule,
        },
        "calibration": {
            "alpha": float(getattr(prof, "alpha", float("nan"))),
            "threshold": float(getattr(prof, "threshold", float("nan"))),
            "mu_sd": float(getattr(prof, "mu_sd", float("nan"))),
            "sigma_sd": float(getattr(prof, "sigma_sd", float("nan"))),
        },
        "nominal_sd": {
            "runs": len(run_means),
            "mean": float(sd_heldout.mean()) if sd_heldout.size else float("nan"),
            "std": float(sd_heldout.std()) if sd_heldout.size else float("nan"),
            "std_of_run_means": float(np.std(run_means)) if run_means else float("nan"),
            "max": float(sd_heldout.max()) if sd_heldout.size else float("nan"),
        },
        "instability_definitions": [
            {"name": d.name, "signal": d.signal, "level": d.level, "sustain_s": d.sustain_s, "window_s": d.window_s}
            for d in ctx.instability
        ]
        if result.instability_names is None
        else [{"name": n} for n in inst_names],
        "primary_instability": primary,
        "detectors": detectors,
        "paper": PAPER,
        "elapsed_s": result.elapsed_s,
        "notes": list(result.notes),
    }
    if getattr(result, "adaptive", None):
        ad = summarize_adaptive(result.adaptive)
        summary["adaptive_attacker"] = {
            "what": "threshold-aware attacker (stealthy accelerometer bias) against a copy of the calibrated detector "
            "with the default rule or the paper's rule; per detector the largest true tracking error (m) between onset "
            "and its first warning (the whole flight after onset if it never warned), over the seeds",
            "attacker_target": dict(ATTACKER_TARGET),
            "table": ad["table"],
            "runs": ad["runs"],
        }
    env = getattr(result, "envelope", None)
    if env is not None:
        e = summarize(env)
        summary["envelope_calibration"] = {
            "what": "calibrated on the calibration flights plus the envelope flights (RunSpec.envelope_calibration); "
            "scored on every other run (the envelope flights excluded)",
            "calibration": e["calibration"],
            "nominal_sd": e["nominal_sd"],
            "protocol": {k: e["protocol"][k] for k in ("calibration_runs", "heldout_nominal_runs", "attack_runs")},
            "detectors": e["detectors"],
        }
    return json_ready(summary)


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------
def _fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return "–" if not math.isfinite(x) else f"{x:.{nd}f}"
    return str(x)


def _csv_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for det, b in summary["detectors"].items():
        for sc, nb in b["nominal_by_scenario"].items():
            rows.append({"kind": "nominal", "detector": det, "attack": "none", "scenario": sc, "runs": nb["runs"],
                         "false_alarm_runs": nb["false_alarm_runs"], "false_warnings": nb["false_warnings"],
                         "false_warnings_per_hour": nb["false_warnings_per_hour"]})
        rows.append({"kind": "nominal", "detector": det, "attack": "none", "scenario": "all", "runs": b["nominal_runs"],
                     "false_alarm_runs": b["false_alarm_runs"], "false_warnings": b["false_warnings"],
                     "false_warnings_per_hour": b["false_warnings_per_hour"]})
        for att, ab in b["attacks"].items():
            for sc, blk in list(ab.get("by_scenario", {}).items()) + [("all", ab)]:
                rows.append({
                    "kind": "attack", "detector": det, "attack": att, "scenario": sc, "runs": blk["runs"],
                    "detected": blk["detected"], "detection_rate": blk["detection_rate"],
                    "mean_delay_s": blk["mean_delay_s"], "min_delay_s": blk["min_delay_s"], "max_delay_s": blk["max_delay_s"],
                    "mean_lead_time_s": blk["mean_lead_time_s"], "min_lead_time_s": blk["min_lead_time_s"],
                    "max_lead_time_s": blk["max_lead_time_s"], "warned_before_instability": blk["warned_before_instability"],
                    "median_pos_error_at_warning_m": blk["median_pos_error_at_warning_m"],
                    "pre_onset_warnings": blk["pre_onset_warnings"],
                })
    if "nominal_sd" in summary:
        n = summary["nominal_sd"]
        rows.append({"kind": "nominal_sd", "detector": "stability_drift", "attack": "none", "scenario": "paper_scenarios",
                     "runs": n["runs"], "sd_mean": n["mean"], "sd_std": n["std"]})
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v) for k, v in r.items()})


def _regimes_total(by_regime: dict[str, Any], keep) -> dict[str, int]:
    """Held-out runs and runs with a false warning summed over the regimes whose name ``keep`` accepts ({} if none)."""
    blocks = [b for r, b in by_regime.items() if keep(r)]
    if not blocks:
        return {}
    return {"runs": sum(b.get("runs", 0) for b in blocks), "false_alarm_runs": sum(b.get("false_alarm_runs", 0) for b in blocks)}


def _claim_cells(detectors: dict[str, Any], nsd: dict[str, Any]) -> list[str]:
    """Our value for each paper claim (same order as ``_CLAIMS``) from one calibration's detectors."""
    sdet = detectors.get("stability_drift", {})
    att = sdet.get("attacks", {})
    cells: list[str] = []
    mean, std = nsd.get("mean"), nsd.get("std")
    cv = (std / mean) if mean and std is not None else None
    cells.append(f"{_fmt(mean, 3)} ± {_fmt(std, 3)} (CV {_fmt(cv)}), {nsd.get('runs')} held-out runs")
    nbs = sdet.get("nominal_by_scenario", {})
    agg = _regimes_total(nbs, lambda r: r.startswith("aggressive"))
    gust = _regimes_total(nbs, lambda r: "+" in r)
    cells.append(
        f"{sdet.get('false_alarm_runs')} of {sdet.get('nominal_runs')} held-out runs warned "
        f"({_fmt(sdet.get('false_warnings_per_hour'), 1)} /h); aggressive: {agg.get('false_alarm_runs', '–')} of {agg.get('runs', '–')}"
        + (f"; in gusty wind: {gust['false_alarm_runs']} of {gust['runs']}" if gust else "")
    )
    for a in ATTACKS:
        ab = att.get(a, {})
        cells.append(
            f"{_fmt(ab.get('mean_lead_time_s'))} s (min {_fmt(ab.get('min_lead_time_s'))}, max {_fmt(ab.get('max_lead_time_s'))}; "
            f"over {ab.get('lead_time_runs', 0)} of {ab.get('runs', 0)} runs; {ab.get('warned_before_instability', 0)} warned first)"
        )
    per_sc = [blk.get("mean_lead_time_s") for a in ATTACKS for blk in att.get(a, {}).get("by_scenario", {}).values()]
    per_sc = [v for v in per_sc if v is not None]
    cells.append(f"{_fmt(min(per_sc))} – {_fmt(max(per_sc))} s (means per scenario and attack)" if per_sc else "–")
    pe = [att.get(a, {}).get("median_pos_error_at_warning_m") for a in ATTACKS]
    cells.append(f"imu_bias {_fmt(pe[0])} m, timing_jitter {_fmt(pe[1])} m")
    for a in ATTACKS:
        rd = detectors.get("residual", {}).get("attacks", {}).get(a, {})
        cells.append(
            f"residual: {rd.get('detected', 0)}/{rd.get('runs', 0)} detected, mean delay {_fmt(rd.get('mean_delay_s'))} s; "
            f"stability drift: {att.get(a, {}).get('detected', 0)}/{att.get(a, {}).get('runs', 0)}, {_fmt(att.get(a, {}).get('mean_delay_s'))} s"
        )
    return cells


_CLAIMS: tuple[tuple[str, str], ...] = (
    ("nominal SD mean ± std", "0.016 ± 0.006 (CV 0.38), 20 runs"),
    ("false warnings, nominal + aggressive", "0"),
    ("mean lead time, imu_bias", "6.8 s"),
    ("mean lead time, timing_jitter", "5.1 s"),
    ("lead time range over scenarios × attacks", "4.9 – 7.3 s"),
    ("median position error at the warning", "< 0.12 m (bias drift)"),
    ("detection delay, imu_bias: residual vs stability drift", "residual only late (~40 s vs ~12 s)"),
    ("detection delay, timing_jitter: residual vs stability drift", "residual quiet until late (vs ~8 s)"),
)


def _paper_comparison(summary: dict[str, Any]) -> tuple[list[str], list[str], list[str]]:
    """Header, rows of the paper-vs-ours table, and the honest notes."""
    sdet = summary["detectors"].get("stability_drift", {})
    cols = [_claim_cells(summary["detectors"], summary.get("nominal_sd", {}))]
    header = ["| claim | paper | skydrift |", "|---|---|---|"]
    env = summary.get("envelope_calibration")
    if env:
        cols.append(_claim_cells(env["detectors"], env.get("nominal_sd", {})))
        header = ["| claim | paper | skydrift (primary calibration) | skydrift (calibration also covers the envelope flights) |",
                  "|---|---|---|---|"]
    rows = [f"| {c} | {pv} | " + " | ".join(col[i] for col in cols) + " |" for i, (c, pv) in enumerate(_CLAIMS)]
    notes: list[str] = []
    notes.append(
        "Nominal SD: the paper does not say how the 12 state components are scaled in D_t, so its absolute "
        "0.016 is not comparable with ours (we use the divergence norm chosen in calibration; with the "
        "'normalized' norm D is of order 1 in nominal flight). The spread relative to the mean (CV) is the comparable part."
    )
    agg = _regimes_total(sdet.get("nominal_by_scenario", {}), lambda r: r.startswith("aggressive"))
    if sdet.get("false_alarm_runs"):
        notes.append(
            "False warnings: the threshold T = mu + 2.5 sigma is computed from calibration flights only and was not tuned "
            "afterwards; held-out flights that exceed it are reported as they are."
        )
    if agg.get("false_alarm_runs"):
        others = sum(nb["false_alarm_runs"] for sc, nb in sdet.get("nominal_by_scenario", {}).items() if not sc.startswith("aggressive"))
        covered = [r for r in summary.get("protocol", {}).get("settings", {}).get("regimes", []) if r.startswith("aggressive")]
        notes.append(
            f"Aggressive flights: {agg['false_alarm_runs']} of {agg['runs']} warned (other regimes: {others} runs). "
            "The paper reports none. "
            + ("The calibration includes aggressive flights (" + ", ".join(covered) + "), so these are warnings on "
               "maneuvers of a kind the baseline has seen." if covered else
               "The calibration never saw aggressive dynamics, so the model residuals of hard maneuvers fall outside the "
               "learned baseline.")
            + (" The second column calibrates on the envelope flights too (same alpha, nothing learned from attacks)." if env else "")
        )
    notes.append(
        "Lead time depends on what counts as 'visible instability', which the paper does not define; we report "
        f"several definitions (primary: {summary.get('primary_instability')}). A run that never becomes visibly "
        "unstable, or is never warned about, has no lead time and is left out of the mean (counts given); "
        "negative lead times (warning after instability) are included."
    )
    if summary.get("source") == "simulator":
        notes.append(
            "Our runs come from skydrift's built-in simulator, not PX4 + Gazebo; attack intensities are ours (see the "
            "protocol settings), chosen to destabilise within the flight, not to match unpublished paper values. "
            "Longer lead times than the paper's mostly reflect slower attacks, not a better detector."
        )
    return header, rows, notes


def _detector_table(summary: dict[str, Any], att: str) -> list[str]:
    lines = [
        "| detector | scenario | runs | detected | delay mean [min, max] (s) | lead mean [min, max] (s) | warned before instability | median pos. err. at warning (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for det, b in summary["detectors"].items():
        ab = b["attacks"].get(att)
        if not ab or not ab["runs"]:
            continue
        for sc, blk in list(ab.get("by_scenario", {}).items()) + [("**all**", ab)]:
            lines.append(
                f"| {det} | {sc} | {blk['runs']} | {blk['detected']} | {_fmt(blk['mean_delay_s'])} [{_fmt(blk['min_delay_s'])}, {_fmt(blk['max_delay_s'])}] "
                f"| {_fmt(blk['mean_lead_time_s'])} [{_fmt(blk['min_lead_time_s'])}, {_fmt(blk['max_lead_time_s'])}] "
                f"| {blk['warned_before_instability']} / {blk['runs_with_instability']} | {_fmt(blk['median_pos_error_at_warning_m'])} |"
            )
    return lines


def _per_run_table(result: EvaluationResult) -> list[str]:
    """Delay / lead time of every detector on every attack run (for small sets such as recorded logs)."""
    runs = [s for s in result.scores if s.attack is not None]
    primary = result.instability[0] if result.instability else ""
    dets = [d for d in DETECTORS if any(d in s.detectors for s in runs)]
    lines = [
        f"Per detector: delay after onset / lead time to `{primary}` (s); – = no warning after onset (or no instability).",
        "",
        "| run | attack | instability after onset (s) | " + " | ".join(dets) + " |",
        "|---|---|---|" + "---|" * len(dets),
    ]
    for s in runs:
        ti = s.instability_s.get(primary, float("nan")) - s.onset_s
        cells = []
        for d in dets:
            sc = s.detectors.get(d)
            cells.append("–" if sc is None else f"{_fmt(sc.delay_s, 1)} / {_fmt(sc.lead_time_s.get(primary, float('nan')), 1)}")
        lines.append(f"| {s.run_id} | {s.attack} {s.variant} | {_fmt(ti, 1)} | " + " | ".join(cells) + " |")
    return lines


def _adaptive_table(ad: dict[str, Any]) -> list[str]:
    """Markdown table: scenario x attacker rows, one column per detector (largest hidden error, warned runs)."""
    table = ad["table"]
    dets = [d for d in DETECTORS if any(d in cell for sc in table.values() for cell in sc.values())]
    out = ["Largest true tracking error (m) the threshold-aware attacker reached before each detector's first warning "
           "(warned runs / runs in brackets; no warning = the whole flight after onset). The attacker adapts to the "
           "stability-drift rule it is aware of; the baselines are scored on the same flights.", "",
           "| scenario | attacker aware of | " + " | ".join(dets) + " |", "|---|---|" + "---|" * len(dets)]
    for sc, by_rule in table.items():
        for rule, cell in by_rule.items():
            # no error sample between onset and warning: the detector was already in alarm at the onset
            vals = [(f"{_fmt(cell[d]['max_hidden_error_m'])}" if cell[d]["max_hidden_error_m"] is not None else "in alarm at onset")
                    + f" ({cell[d]['warned_runs']}/{cell[d]['runs']})" if d in cell else "–" for d in dets]
            out.append(f"| {sc} | {rule} rule | " + " | ".join(vals) + " |")
    return out


def _markdown(summary: dict[str, Any], figures: Sequence[str], per_run: Sequence[str] = ()) -> str:
    p = summary["protocol"]
    cal = summary["calibration"]
    out = [f"# skydrift evaluation ({summary['source']})", ""]
    out.append(
        f"{p['runs']} runs: {p['calibration_runs']} calibration (threshold and baseline levels learned here only), "
        f"{p['heldout_nominal_runs']} held-out nominal (false warnings only), {p['attack_runs']} attack runs. "
        + (f"Seed {p['seed']}, quick={p['quick']}, " if p.get("seed") is not None else "")
        + f"elapsed {_fmt(summary.get('elapsed_s'), 1)} s."
    )
    out += ["", f"Stability drift: alpha = {_fmt(cal['alpha'])}, mu_SD = {_fmt(cal['mu_sd'], 4)}, sigma_SD = {_fmt(cal['sigma_sd'], 4)}, T = {_fmt(cal['threshold'], 4)}. "
            f"Rule of `stability_drift`: **{p.get('rule', 'default')}**"
            + (" (the paper rule alone: its row and `stability_drift_paper` are the same detector)." if p.get("rule") == "paper"
               else " (CUSUM of the drift excess and a limit on it; `stability_drift_paper` is the paper's rule beside it)."), ""]
    out.append("Visible instability definitions: " + ", ".join(
        f"`{d['name']}`" + (f" ({d['signal']} > {d['level']:.3g}" + (f" for {d['sustain_s']} s" if d.get("sustain_s") else "") + ")" if "signal" in d else "")
        for d in summary["instability_definitions"]
    ) + f"; primary: `{summary['primary_instability']}`. Lead time = t_instability − t_warning; delay = t_warning − t_onset.")
    header, rows, notes = _paper_comparison(summary)
    out += ["", "## Paper vs. skydrift", "", *header, *rows, "", "### Notes", ""]
    out += [f"- {n}" for n in notes + list(summary.get("notes", []))]
    out += ["", "## False warnings in healthy flight (held-out runs)", "",
            "| detector | threshold (h for the default rule, T for the paper rule) | runs | runs with a warning | warnings | per run | per flight hour | by scenario (runs warned / runs) |",
            "|---|---|---|---|---|---|---|---|"]
    for det, b in summary["detectors"].items():
        bys = ", ".join(f"{sc} {nb['false_alarm_runs']}/{nb['runs']}" for sc, nb in b["nominal_by_scenario"].items())
        out.append(f"| {det} | {_fmt(b.get('threshold'), 4)} | {b['nominal_runs']} | {b['false_alarm_runs']} | {b['false_warnings']} | "
                   f"{_fmt(b['false_warnings_per_run'])} | {_fmt(b['false_warnings_per_hour'], 1)} | {bys} |")
    for det, b in summary["detectors"].items():
        if "promised_false_warnings" in b:
            def g(x: Any) -> str:
                return "–" if x is None or not math.isfinite(x) else f"{x:.2g}"

            out += ["", f"The alarm levels of `{det}` promised {g(b['promised_false_warnings'])} false warnings over these "
                        f"held-out flights ({g(b['promised_false_warnings_per_hour'])} /h, the calibrations' fitted tails); "
                        f"{b['false_warnings']} came. The chance of {b['false_warnings']} or more if the promise held: "
                        f"{g(b['chance_of_as_many_if_promised'])} (Poisson); a small chance says the calibration flights were "
                        "too few to show the nominal tail."]
    first = [(det, b["earlier_than_every_baseline"]) for det, b in summary["detectors"].items() if "earlier_than_every_baseline" in b]
    if first:
        out += ["", "## Warned before every baseline", "",
                f"Attack runs in which the rule warned strictly before each of {', '.join(first[0][1]['baselines'])} "
                "(a baseline that never warned counts as later; a run the rule missed counts as lost).", "",
                "| rule | attack runs won | " + " | ".join(ATTACKS) + " |", "|---|---|" + "---|" * len(ATTACKS)]
        for det, e in first:
            cells = [f"{e['by_attack'].get(a, {}).get('earlier_runs', 0)}/{e['by_attack'].get(a, {}).get('runs', 0)}" for a in ATTACKS]
            out.append(f"| {det} | {e['earlier_runs']}/{e['runs']} ({_fmt(100 * e['fraction'] if e['runs'] else None, 0)} %) | "
                       + " | ".join(cells) + " |")
    for att in ATTACKS:
        out += ["", f"## {att}", "", *_detector_table(summary, att)]
        sd = summary["detectors"].get("stability_drift", {}).get("attacks", {}).get(att, {})
        for key, label in (("by_variant", "variant"), ("by_intensity", "intensity level")):
            if sd.get(key):
                out += ["", f"Stability drift by {label}: " + "; ".join(
                    f"{k}: {v['detected']}/{v['runs']} detected, delay {_fmt(v['mean_delay_s'])} s, lead {_fmt(v['mean_lead_time_s'])} s"
                    for k, v in sd[key].items())]
        if sd.get("lead_time_by_definition_s"):
            out += ["", "Stability-drift lead time by instability definition: " + ", ".join(
                f"`{k}` {_fmt(v['mean'])} s (n={v['n']})" for k, v in sd.get("lead_time_by_definition_s", {}).items())]
    if per_run:
        out += ["", "## Every attack run", "", *per_run]
    if summary.get("adaptive_attacker"):
        out += ["", "## Adaptive attacker: damage that stays hidden", "", *_adaptive_table(summary["adaptive_attacker"])]
    env = summary.get("envelope_calibration")
    if env:
        c = env["calibration"]
        out += ["", "## Secondary: calibration that includes the envelope flights", "",
                f"Calibrated on {env['protocol']['calibration_runs']} flights (the calibration flights plus "
                f"{env['protocol']['calibration_runs'] - summary['protocol']['calibration_runs']} envelope flights): "
                f"T = {_fmt(c['threshold'], 4)} (mu {_fmt(c['mu_sd'], 4)}, sigma {_fmt(c['sigma_sd'], 4)}). "
                f"Scored on the other {env['protocol']['heldout_nominal_runs']} held-out and {env['protocol']['attack_runs']} attack runs. "
                "This asks whether the aggressive false warnings are a matter of what the nominal baseline covers.", "",
                "| detector | false-alarm runs (aggressive) | imu_bias detected / lead mean (s) | timing_jitter detected / lead mean (s) |",
                "|---|---|---|---|"]
        for det, b in env["detectors"].items():
            agg = b["nominal_by_scenario"].get("aggressive", {})
            ib, tj = b["attacks"].get("imu_bias", {}), b["attacks"].get("timing_jitter", {})
            out.append(f"| {det} | {b['false_alarm_runs']}/{b['nominal_runs']} ({agg.get('false_alarm_runs', '–')}/{agg.get('runs', '–')}) | "
                       f"{ib.get('detected', 0)}/{ib.get('runs', 0)}, {_fmt(ib.get('mean_lead_time_s'))} | "
                       f"{tj.get('detected', 0)}/{tj.get('runs', 0)}, {_fmt(tj.get('mean_lead_time_s'))} |")
    if figures:
        out += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    out += ["", "Definitions of every number: docs/evaluation.md.", ""]
    return "\n".join(out)


def write_report(result: EvaluationResult, out_dir: str | Path, figures: bool = True) -> dict[str, Any]:
    """Write summary.json, summary.csv, summary.md, runs.csv (and figures) to ``out_dir``; return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    figs: list[str] = []
    if figures:
        from .figures import draw_figures  # matplotlib loads only when figures are drawn

        figs = draw_figures(result, out)
    summary["figures"] = [Path(f).name for f in figs]
    summary["runs"] = json_ready([s.to_summary() for s in result.scores])
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    _write_csv(out / "summary.csv", _csv_rows(summary))
    _write_csv(out / "runs.csv", [s.to_row() for s in list(result.calibration_scores) + list(result.scores)])
    n_attack = sum(1 for s in result.scores if s.attack is not None)
    per_run = _per_run_table(result) if (result.protocol is None or n_attack <= 30) else []
    (out / "summary.md").write_text(_markdown(summary, figs, per_run))
    return summary
