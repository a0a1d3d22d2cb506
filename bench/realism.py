"""Realism check of the built-in simulator against real PX4 SITL flights (issue 12).

Calibrates the default detector (``skydrift.calibration.calibrate``) once on simulator nominal
flights (hover, slow line, square; three seeds each) and once on the lockstep PX4 SITL nominal
flights of ``$SKYDRIFT_SHARED/data/px4sitl`` (``{hover,slow_line,square}_nominal_0[1-3].tlog``),
and prints side by side:

* the nominal residual RMS per group (the profile's ``residual_scale``: position [0:3],
  velocity [3:6], attitude [6:9], rate [9:12]; RMS over the three axes of a group);
* the nominal tracking error (true position vs setpoint: mean, 95th percentile, max);
* the detector's warning delays on the PX4 attack runs and on simulator flights under the same
  ramps (each calibrated on its own nominal flights), with the time the true error first
  exceeds 2 m, and the false warnings on the nominal flights.

The last line is ``residual_ratio_pos=… vel=… att=… rate=…`` (simulator / PX4; target 0.5-2).
Run: ``python bench/realism.py``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from skydrift.attacks import ImuBiasDrift
from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.sim import simulate
from skydrift.alignment.logs import read_log

GROUPS = ("pos", "vel", "att", "rate")
SIM_SCENARIO = {"hover": "hover", "slow_line": "slow", "square": "square"}
SIM_SEEDS = (0, 1, 2)
ONSET_S = 20.0
# PX4 attack runs: (name, sensor, rate per s as PARAM_SET; the corrected reading is raw - offset)
PX4_ATTACKS = (
    ("hover_imu_bias_acc_x_01", "accel", 0.15),
    ("hover_imu_bias_gyro_x_01", "gyro", 0.02),
    ("slow_line_imu_bias_acc_x_01", "accel", 0.1),
    ("square_imu_bias_gyro_x_01", "gyro", 0.015),
)


def group_rms(profile) -> np.ndarray:
    """Per-group RMS of the nominal residual scales (pos, vel, att, rate)."""
    r = np.asarray(profile.residual_scale[:12], dtype=float)
    return np.array([np.sqrt(np.mean(r[i:i + 3] ** 2)) for i in (0, 3, 6, 9)])


def first_warning_after(result, t0: float) -> float:
    ts = [w.t_s for w in result.warnings if w.t_s >= t0]
    return min(ts) - t0 if ts else float("nan")


def fmt(x: float, unit: str = "s") -> str:
    return f"{x:6.1f} {unit}" if np.isfinite(x) else "   never"


def main() -> int:
    data = Path(os.environ.get("SKYDRIFT_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data" / "px4sitl"
    if not data.is_dir():
        print(f"PX4 SITL data not found in {data} (set SKYDRIFT_SHARED)", file=sys.stderr)
        return 2

    # -- nominal flights and calibration
    px4_paths = sorted(p for s in SIM_SCENARIO for p in data.glob(f"{s}_nominal_0[1-3].tlog"))
    px4_nominal = [read_log(p).samples for p in px4_paths]
    px4_profile = calibrate(px4_nominal, sources=[p.name for p in px4_paths])
    sim_flights = {(s, seed): simulate(SIM_SCENARIO[s], seed=seed) for s in SIM_SCENARIO for seed in SIM_SEEDS}
    sim_profile = calibrate([f.telemetry for f in sim_flights.values()],
                            sources=[f"sim:{SIM_SCENARIO[s]}:seed={seed}" for s, seed in sim_flights])
    sim_rms, px4_rms = group_rms(sim_profile), group_rms(px4_profile)

    print(f"calibrated on {len(sim_flights)} simulator and {len(px4_paths)} PX4 SITL nominal flights")
    print("\nnominal residual RMS per group      simulator        PX4    sim/PX4")
    for g, a, b in zip(GROUPS, sim_rms, px4_rms):
        print(f"  {g:5s}                            {a:9.3e}  {b:9.3e}  {a / b:7.2f}")

    # -- nominal tracking error
    print("\nnominal tracking error (m)          simulator mean/p95/max      PX4 mean/p95/max")
    for s, sim_name in SIM_SCENARIO.items():
        err = np.concatenate([f.truth.tracking_error_m for (sc, _), f in sim_flights.items() if sc == s])
        px = [json.loads(p.with_suffix(".json").read_text())["ground_truth_summary"] for p in px4_paths if p.name.startswith(s + "_")]
        pm = np.mean([g["scenario_err3d_mean_m"] for g in px])
        pp = np.mean([g["scenario_err3d_p95_m"] for g in px])
        pmax = np.max([g["max_err3d_after_start_m"] for g in px])
        print(f"  {s:10s}                        {err.mean():5.2f} {np.percentile(err, 95):5.2f} {err.max():5.2f}"
              f"        {pm:5.2f} {pp:5.2f} {pmax:5.2f}")

    # -- false warnings on the nominal flights (each detector on its own calibration flights)
    sim_det, px4_det = StabilityDriftDetector(sim_profile), StabilityDriftDetector(px4_profile)
    fw_sim = sum(len(sim_det.run(f.telemetry).warnings) for f in sim_flights.values())
    fw_px4 = sum(len(px4_det.run(s).warnings) for s in px4_nominal)
    print(f"\nfalse warnings on the nominal flights: simulator {fw_sim} in {len(sim_flights)}, PX4 {fw_px4} in {len(px4_nominal)}")

    # -- warning delays under the same IMU bias ramps
    print("\nIMU bias ramp (from onset)          warning delay sim / PX4     true error > 2 m sim / PX4")
    for name, sensor, rate in PX4_ATTACKS:
        side = json.loads((data / f"{name}.json").read_text())
        t_on = side["times"]["t_on"]["tlog_rel_s"]
        px4_delay = first_warning_after(px4_det.run(read_log(data / f"{name}.tlog").samples), t_on)
        px4_err2 = side["ground_truth_summary"]["thresholds"]["2.0"]["since_t_on"]["first_rel_t_on_s"]
        px4_err2 = float("nan") if px4_err2 is None else float(px4_err2)
        ramp = (-rate, 0.0, 0.0)  # the PX4 run's offset is subtracted from the reading
        atk = (ImuBiasDrift(onset_s=ONSET_S, accel_rate_m_s3=ramp) if sensor == "accel"
               else ImuBiasDrift(onset_s=ONSET_S, accel_rate_m_s3=(0.0, 0.0, 0.0), gyro_rate_rad_s2=ramp))
        f = simulate(SIM_SCENARIO[name.split("_imu")[0]], attack=atk, seed=7)
        sim_delay = first_warning_after(sim_det.run(f.telemetry), ONSET_S)
        t, e = f.truth.t_s, f.truth.tracking_error_m
        over = np.flatnonzero((t >= ONSET_S) & (e > 2.0))
        sim_err2 = t[over[0]] - ONSET_S if over.size else float("nan")
        print(f"  {name:32s}  {fmt(sim_delay)} / {fmt(px4_delay)}      {fmt(sim_err2)} / {fmt(px4_err2)}")

    ratio = sim_rms / px4_rms
    print()
    print(" ".join(f"residual_ratio_{g}={r:.2f}" for g, r in zip(GROUPS, ratio)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
