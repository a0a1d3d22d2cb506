"""Scoring recorded flights: a folder of logs with sidecar JSON (the PX4 SITL evaluation set format).

Each run ``<name>`` is ``<name>.json`` (scenario, attack, event times, ground-truth
summary, PX4 board) next to a log (``<name>.tlog``, else ``<name>.ulg[.xz]``) and,
optionally, ``<name>.gt.csv.gz`` (20 Hz ground truth, setpoint and EKF estimate on the
tlog's clock). The rules, as the data set's README asks:

* flights are grouped by PX4 build (``px4.board``): the no-lockstep build (the jitter
  runs and their own nominal baselines) has different baseline timing from the
  lockstep build, so each group is calibrated on its own nominal flights and its
  attack runs are scored with that calibration;
* leave-one-flight-out within each group: every nominal flight (aggressive ones
  included) is scored by a profile calibrated on the group's other nominal flights and
  counts false warnings only; every attack run is scored by a profile calibrated on all
  of them (``--calibrate-from DIR2``: the nominal flights of another folder instead); a
  run with an attack label never calibrates;
* visible instability comes from the sidecar's ground-truth error crossings after
  onset (``gt_2m``, ``gt_3m``, ``gt_2m_sust1s``), mapped from the PX4 clock to the
  tlog clock through the gt.csv's (ulog_us, unix_s) pairs. Nominal PX4 flights
  already wander 1.5-2.4 m (square corners reach 2.4 m), so the primary definition
  ``gt_visible`` is the 3 m crossing for the square and the 2 m crossing otherwise.

A run that cannot be read or scored is skipped with its reason in the notes; the
others are still scored.
"""

from __future__ import annotations

import gzip
import json
import logging
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..alignment.logs import read_log
from ..errors import SkydriftError, TelemetryError
from ..samples import SampleArrays
from .protocol import RunSpec
from .sidecar import ValidationError, attack_label, sidecar_error, validate_sidecar
from .runner import EvaluationResult, FlightData, RunScore, ScoringContext, calibrate_context, default_workers, parallel_map, score_flight

log = logging.getLogger(__name__)

PRIMARY = "gt_visible"
INSTABILITY_NAMES = (PRIMARY, "gt_2m", "gt_3m", "gt_2m_sust1s")
_ATTACKS = {"imu_bias_drift": "imu_bias", "timing_jitter": "timing_jitter"}
"""The sidecar's attack labels as the evaluation names them (other labels: as they are)."""


@dataclass
class LogRun:
    """One recorded run found in the folder."""

    name: str
    sidecar: dict[str, Any]
    log_path: Path
    gt_path: Path | None

    @property
    def scenario(self) -> str:
        return str(self.sidecar.get("scenario", "unknown"))

    @property
    def attack(self) -> str | None:
        label = attack_label(self.sidecar)
        return _ATTACKS.get(label, label)

    @property
    def board(self) -> str:
        px4 = self.sidecar.get("px4") or {}
        b = str(px4.get("board", "default"))
        return "nolockstep" if "nolockstep" in b else "default"

    @property
    def variant(self) -> str:
        if self.attack == "imu_bias":
            param = str((self.sidecar.get("attack_params") or {}).get("param", ""))
            return "gyro" if "GYRO" in param.upper() else "accel"
        return "jitter" if self.attack == "timing_jitter" else ""


def find_runs(folder: str | Path, skipped: list[str] | None = None, option: str = "--logs") -> list[LogRun]:
    """Every ``<name>.json`` sidecar in ``folder`` with a readable log next to it (sorted by name);
    ``option`` names the folder in the errors (``--logs`` or ``--calibrate-from``).

    A sidecar that cannot be read, is not a run's, has fields of the wrong type (``sidecar``)
    or has no log beside it is skipped with a logged warning, also appended to ``skipped``.
    """
    d = Path(folder)
    if not d.exists():
        raise FileNotFoundError(f"{option} folder not found: {d}")
    if not d.is_dir():
        raise NotADirectoryError(f"{option} is not a folder: {d}")
    runs = []
    skipped = [] if skipped is None else skipped
    for js in sorted(d.glob("*.json")):
        try:
            meta = json.loads(js.read_text())
        except (OSError, ValueError) as exc:
            _noted(skipped, f"skipped {js.name}: unreadable sidecar ({exc})")
            continue
        if not isinstance(meta, dict) or "scenario" not in meta or "attack" not in meta:
            _noted(skipped, f"skipped {js.name}: not a run sidecar (no scenario/attack)")
            continue
        try:
            meta = validate_sidecar(meta)
        except ValidationError as exc:
            _noted(skipped, f"skipped {js.name}: invalid sidecar, {sidecar_error(exc)}")
            continue
        name = js.name[: -len(".json")]
        log_path = None
        for ext in (".tlog", ".ulg", ".ulg.xz", ".tlog.xz"):
            p = d / f"{name}{ext}"
            if p.exists():
                log_path = p
                break
        if log_path is None:
            _noted(skipped, f"skipped {name}: no log (.tlog / .ulg[.xz]) next to the sidecar")
            continue
        gt = d / f"{name}.gt.csv.gz"
        runs.append(LogRun(name=name, sidecar=meta, log_path=log_path, gt_path=gt if gt.exists() else None))
    if not runs:
        raise TelemetryError(f"{d}: no run sidecars (<name>.json with scenario/attack) with a log next to them")
    return runs


GT_COLUMNS = ("unix_s", "err3d", "gt_roll", "gt_pitch", "est_x", "est_y", "est_z", "sp_x", "sp_y", "sp_z")
"""The ground-truth extract's columns that scoring reads (``<run>.gt.csv.gz``, see the data set's README)."""


def _read_gt(path: Path) -> dict[str, np.ndarray]:
    """The ground-truth extract's columns (``TelemetryError`` when it is empty or lacks one)."""
    with gzip.open(path, "rt") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # numpy's "empty input": judged below, with the file named
        header = fh.readline().strip().split(",")
        data = np.genfromtxt(fh, delimiter=",", dtype=float)
    data = np.atleast_2d(data)
    missing = [c for c in GT_COLUMNS if c not in header]
    if missing or data.shape[0] < 2 or data.shape[1] != len(header):
        why = f"no column {', '.join(missing)}" if missing else f"{data.shape[0]} rows of {data.shape[1]} columns"
        raise TelemetryError(f"{path.name}: not a ground-truth extract ({why})")
    return {h: data[:, i] for i, h in enumerate(header)}


def _event_unix_s(meta: dict[str, Any], key: str) -> float:
    ev = (meta.get("times") or {}).get(key)
    if not ev:
        return float("nan")
    v = ev.get("unix_s")
    return float(v) if v is not None else float("nan")


def _instability_times(run: LogRun, gt: dict[str, np.ndarray] | None, t0_unix_s: float, onset_s: float) -> dict[str, float]:
    """Instability times (s, telemetry clock) from the sidecar's ground-truth crossings after onset."""
    out = {k: float("nan") for k in INSTABILITY_NAMES}
    if not math.isfinite(onset_s):
        return out
    thr = ((run.sidecar.get("ground_truth_summary") or {}).get("thresholds") or {})

    def to_tel(entry: dict[str, Any] | None, which: str) -> float:
        if not entry:
            return float("nan")
        us = entry.get(f"{which}_ulog_us")
        rel = entry.get(f"{which}_rel_t_on_s")
        if us is not None and gt is not None and "ulog_us" in gt and "unix_s" in gt and gt["ulog_us"].size > 1:
            return float(np.interp(float(us), gt["ulog_us"], gt["unix_s"]) - t0_unix_s)
        if rel is not None:  # PX4-clock seconds after t_on: ~1 % off in lockstep (see README)
            return float(onset_s + float(rel))
        return float("nan")

    t2 = to_tel((thr.get("2.0") or {}).get("since_t_on"), "first")
    t3 = to_tel((thr.get("3.0") or {}).get("since_t_on"), "first")
    t2s = to_tel((thr.get("2.0") or {}).get("since_t_on"), "sustained1s")
    out.update({"gt_2m": t2, "gt_3m": t3, "gt_2m_sust1s": t2s})
    out[PRIMARY] = t3 if run.scenario == "square" else t2
    return out


def read_run(run: LogRun) -> FlightData:
    """Read one recorded run into ``FlightData`` (telemetry from the log, truth from gt.csv)."""

    ld = read_log(run.log_path)
    tel: SampleArrays = ld.samples
    if len(tel) < 10:
        raise TelemetryError(f"{run.name}: only {len(tel)} airborne samples")
    t0 = float(ld.t0_unix_s)
    onset = _event_unix_s(run.sidecar, "t_on") - t0 if run.attack is not None else float("nan")
    if run.attack is not None and not math.isfinite(onset):
        rel = ((run.sidecar.get("times") or {}).get("t_on") or {}).get("tlog_rel_s")
        onset = float(rel) if rel is not None else float("nan")
    gt, truth_note = None, None
    if run.gt_path is not None:
        try:
            gt = _read_gt(run.gt_path)
        except (OSError, ValueError, EOFError) as exc:  # gzip.BadGzipFile is an OSError, TelemetryError a ValueError
            truth_note = f"ground truth unreadable ({exc}): scored without it, no lead times"
    if gt is not None and math.isfinite(t0):
        tt = gt["unix_s"] - t0
        err = gt["err3d"]
        tilt = np.arccos(np.clip(np.cos(gt["gt_roll"]) * np.cos(gt["gt_pitch"]), -1.0, 1.0))
        est = np.column_stack([gt["est_x"], gt["est_y"], gt["est_z"]])
        sp = np.column_stack([gt["sp_x"], gt["sp_y"], gt["sp_z"]])
        obs_gt = np.linalg.norm(est - sp, axis=1)
        ok = np.isfinite(obs_gt)
        observed = np.interp(tel.t_s, tt[ok], obs_gt[ok], left=np.nan, right=np.nan) if ok.sum() > 1 else np.full(len(tel), np.nan)
        # The monitor is armed once the vehicle reached its mission altitude: during the climb the
        # 10 m setpoint is far from the vehicle by design, and after the scenario it lands.
        t_armed = _event_unix_s(run.sidecar, "reached_10m") - t0
        t_end = _event_unix_s(run.sidecar, "scenario_end") - t0
        if math.isfinite(t_armed):
            observed[tel.t_s < t_armed] = np.nan
        if math.isfinite(t_end):
            observed[tel.t_s > t_end] = np.nan
    else:
        tt, err, tilt, observed = np.zeros(0), np.zeros(0), None, np.full(len(tel), np.nan)
    return FlightData(
        run_id=run.name,
        telemetry=tel,
        truth_t_s=tt,
        tracking_error_m=err,
        tilt_rad=tilt,
        observed_error_m=observed,
        estimator_t_s=np.asarray(ld.estimator_t_s, dtype=float),
        estimator_test_ratios=np.asarray(ld.estimator_test_ratios, dtype=float).reshape(len(ld.estimator_t_s), -1),
        onset_s=onset,
        instability_s=_instability_times(run, gt, t0, onset),
        meta={"scenario": run.scenario, "board": run.board, "log": run.log_path.name, **_magnitude_meta(run),
              **({"truth_note": truth_note} if truth_note else {})},
    )


def _magnitude_meta(run: LogRun) -> dict[str, Any]:
    """The attack's ramp from the sidecar, for ``magnitude_at_warning`` (see ``runner.attack_magnitude``)."""
    p = run.sidecar.get("attack_params") or {}
    if run.attack == "imu_bias" and p.get("rate_per_s") is not None:
        return {"attack_rate_per_s": float(p["rate_per_s"]),
                "magnitude_unit": "rad/s" if "GYRO" in str(p.get("param", "")).upper() else "m/s^2"}
    if run.attack == "timing_jitter" and p.get("duty_start") is not None:
        return {"duty_start": float(p["duty_start"]), "duty_end": float(p.get("duty_end", p["duty_start"])),
                "ramp_s": float(p.get("ramp_s", 60.0)), "magnitude_unit": "CPU duty cycle"}
    return {}


def _read_or_error(run: LogRun) -> FlightData | str:
    try:
        return read_run(run)
    except (SkydriftError, OSError, ValueError, KeyError) as exc:
        return f"{type(exc).__name__}: {exc}"


def split_roles(runs: list[LogRun]) -> dict[str, str]:
    """Role of every run under leave-one-flight-out: ``attack`` or ``heldout`` (every nominal flight is
    scored held out, calibrated on the other nominal flights of its build)."""
    return {r.name: ("attack" if r.attack is not None else "heldout") for r in runs}


def _calibrate_task(task: tuple[str, str | None, list[FlightData], float, str, str]) -> ScoringContext | str:
    board, excluded, flights, alpha, vehicle, rule = task
    try:
        return calibrate_context(flights, vehicle=vehicle, alpha=alpha, rule=rule)
    except (SkydriftError, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"


def _read_all(runs: list[LogRun], workers: int, progress: bool, what: str, notes: list[str],
              executor=None) -> list[tuple[LogRun, FlightData]]:
    flights = parallel_map(_read_or_error, runs, workers, what, progress=progress, executor=executor)
    ok = []
    for r, f in zip(runs, flights):
        if isinstance(f, str):
            _noted(notes, f"skipped {r.name}: {f}")
        else:
            if f.meta.get("truth_note"):
                _noted(notes, f"{r.name}: {f.meta['truth_note']}")
            ok.append((r, f))
    return ok


def _noted(notes: list[str], why: str) -> None:
    """A run left out, or read in part: said on the console and kept for the summary's notes."""
    log.warning("%s", why)
    notes.append(why)


def evaluate_logs(folder: str | Path, alpha: float = 2.5, progress: bool = True, workers: int | None = None,
                  vehicle: str = "x500", calibrate_from: str | Path | None = None, rule: str = "default",
                  executor=None) -> EvaluationResult:
    """Score every detector on a folder of recorded runs, calibration kept apart from what is scored.

    Flights are grouped by PX4 build (``px4.board``; the no-lockstep build has other timing).
    Without ``calibrate_from``: leave-one-flight-out — every nominal flight is scored with a
    calibration on the *other* nominal flights of its build (aggressive ones included), and
    every attack run with a calibration on all of them.  With ``calibrate_from``: the nominal
    flights of that folder calibrate (a flight of the same name is left out) and every run of
    ``folder`` is scored.  A run with an attack or fault label never calibrates.

    Parameters
    ----------
    folder : the runs to score (``<name>.json`` sidecars next to the logs).
    alpha : the paper's sensitivity (threshold and CUSUM allowance).
    calibrate_from : a folder of nominal flights to calibrate on instead.
    rule : ``"default"`` (both rules scored) or ``"paper"`` (the paper rule only).
    executor : read and calibrate there instead of local processes (``runner.dask_executor``).
    """

    t_start = time.perf_counter()
    notes: list[str] = []
    runs = find_runs(folder, notes)
    workers = default_workers() if workers is None else int(workers)
    ok = _read_all(runs, workers, progress, "read logs", notes, executor)
    if calibrate_from is not None:
        cal_runs = [r for r in find_runs(calibrate_from, notes, option="--calibrate-from") if r.attack is None]
        if not cal_runs:
            raise TelemetryError(f"{calibrate_from}: no nominal run (attack none) to calibrate on")
        pool_pairs = _read_all(cal_runs, workers, progress, "read calibration logs", notes, executor)
        protocol = f"calibrated on the nominal flights of {Path(calibrate_from).name}"
    else:
        pool_pairs = [(r, f) for r, f in ok if r.attack is None]
        protocol = "leave-one-flight-out calibration within each PX4 build"
    pools: dict[str, list[tuple[LogRun, FlightData]]] = {}
    for r, f in pool_pairs:
        pools.setdefault(r.board, []).append((r, f))
    # one calibration per (build, flight left out); None = nothing left out
    wanted: dict[tuple[str, str | None], None] = {}
    for r, _ in ok:
        excl = r.name if any(c.name == r.name for c, _ in pools.get(r.board, [])) else None
        wanted[(r.board, excl)] = None
    tasks = []
    for board, excl in wanted:
        cal = [f for c, f in pools.get(board, []) if c.name != excl]
        if cal:
            tasks.append((board, excl, cal, alpha, vehicle, rule))
        else:
            notes.append(f"board {board}: no nominal calibration flight{' besides ' + excl if excl else ''}; not scored")
    done = parallel_map(_calibrate_task, tasks, workers, "calibrate", progress=progress, executor=executor)
    contexts: dict[tuple[str, str | None], ScoringContext] = {}
    for (board, excl, cal, *_), ctx in zip(tasks, done):
        if isinstance(ctx, str):
            notes.append(f"board {board}{' without ' + excl if excl else ''}: calibration failed ({ctx})")
        else:
            contexts[(board, excl)] = ctx
    roles = split_roles([r for r, _ in ok])
    scores: list[RunScore] = []
    for r, f in ok:
        excl = r.name if any(c.name == r.name for c, _ in pools.get(r.board, [])) else None
        ctx = contexts.get((r.board, excl))
        if ctx is None:
            continue
        spec = RunSpec(
            run_id=r.name, scenario=r.scenario, role=roles[r.name], seed=-1, duration_s=f.telemetry.duration_s,
            attack=r.attack, attack_params={"onset_s": f.onset_s}, intensity=0 if r.attack else -1, variant=r.variant,
        )
        try:
            sc = score_flight(f, ctx, spec)
        except (SkydriftError, ValueError) as exc:
            notes.append(f"skipped {r.name}: scoring failed ({type(exc).__name__}: {exc})")
            continue
        sc.meta["board"] = r.board
        sc.meta["calibrated_on"] = [c.name for c, _ in pools.get(r.board, []) if c.name != excl]
        scores.append(sc)
    full = {b: c for (b, e), c in contexts.items() if e is None}
    if not contexts:
        raise TelemetryError(f"{folder}: no group of runs could be calibrated; " + "; ".join(notes))
    for b, ctx in sorted(full.items()):
        ev = getattr(ctx.profile, "evidence", None)
        extra = (f"; default rule h = {ev.alarm.h:.4g} sigma*s for {ev.alarm.target_per_hour:g} false warnings/h "
                 f"(expected {ev.alarm.expected_per_hour:.2g}/h)") if ev is not None else ""
        notes.append(f"board {b}: full calibration on {len(pools[b])} nominal flights; paper T = {ctx.profile.threshold:.4g}{extra}")
    main_ctx = full.get("default") or next(iter(full.values()), None) or next(iter(contexts.values()))
    notes.append(f"Protocol: {protocol}; a run with an attack label never calibrates.")
    notes.append(
        "Recorded PX4 SITL (SIH) flights; the paper used PX4 + Gazebo. Calibration sets are small (a few flights per "
        "build), so the alarm levels are rough estimates; counts are tiny and no mean here is statistically strong."
    )
    notes.append(
        "Position error at the warning is the true distance to the setpoint, which in these PX4 SIH flights is already "
        "0.8-1.4 m in nominal hover (GPS noise) and up to 2.4 m at square corners, so the paper's < 0.12 m cannot be "
        "expected here."
    )
    notes.append(
        "Visible instability: primary `gt_visible` = first ground-truth error above 3 m after onset for the square "
        "(its nominal corners reach 2.4 m) and above 2 m otherwise; `gt_2m` (= lead_time_first_2m_s), `gt_3m`, "
        "`gt_2m_sust1s` reported too."
    )
    contexts_by_board = dict(full)
    res = EvaluationResult(
        protocol=None,  # recorded flights: no simulated protocol
        context=main_ctx,
        scores=scores,
        calibration_scores=[],  # leave-one-out: every calibration flight is also a scored run
        elapsed_s=time.perf_counter() - t_start,
        source=f"recorded logs ({Path(folder).name})",
        notes=notes,
    )
    res.primary_instability = PRIMARY
    res.instability_names = INSTABILITY_NAMES
    res.contexts = contexts_by_board
    return res
