"""What the golden tests pin for each small log in tests/data (shared by the test and the regeneration script)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "data"
GOLDEN = Path(__file__).resolve().parent
LOGS = ("sample_px4_events.ulg.xz", "esc_status_log.ulg.xz", "hover_nominal_01_first26s.tlog.xz")


def summarize(name: str) -> dict:
    """Reader output of one log reduced to numbers a regression would change."""
    from skydrift.alignment.logs import read_log

    d = read_log(DATA / name)
    s = d.samples
    a = d.all_samples
    out = {
        "kind": d.kind,
        "autopilot": d.autopilot,
        "airborne_rule": d.airborne_rule,
        "n_all": len(a),
        "n_airborne": len(s),
        "n_segments_airborne": int(len(np.unique(s.segment))),
        "t_s_first_last": [float(s.t_s[0]), float(s.t_s[-1])],
        "t_boot_s_first_last": [float(s.t_boot_s[0]), float(s.t_boot_s[-1])],
        "sample_rate_hz": d.sample_rate_hz,
        "n_estimator_ratios": int(len(d.estimator_t_s)),
        "vehicle_type": d.vehicle_type,
        "state_rate_hz": d.state_rate_hz,
        "not_scored": d.not_scored,
        "est_flags_last": int(s.est_flags[-1]),
        "est_reset_count_last": None if not np.isfinite(s.est_reset_count[-1]) else float(s.est_reset_count[-1]),
    }
    for f in ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "motors", "rate_sp_frd_rad_s", "accel_frd_m_s2",
              "gyro_frd_rad_s"):
        v = getattr(s, f)
        out[f + "_mean"] = [float(x) for x in np.nanmean(v, axis=0)]
        out[f + "_first"] = [float(x) for x in v[0]]
    out["thrust_mean"] = float(np.mean(s.thrust))
    out["thrust_first"] = float(s.thrust[0])
    keep = ("bad_data", "duplicates", "out_of_order", "non_finite", "gaps", "clock_resets", "stale_state",
            "stale_control", "logger_dropouts", "file_corruption", "thrust_source", "rate_source", "segments")
    out["stats"] = {k: d.stats[k] for k in keep if k in d.stats}
    return out
