"""ArduPilot DataFlash records -> aligned samples, by zero-order hold on the EKF state.

The timeline is the EKF's XKF1 of core 0 (NKF1 for EKF2 logs): position PN,
PE, PD (m) and velocity VN, VE, VD (m/s), NED.  Every other message is held at
those times (``zoh``):

* attitude: ATT Roll, Pitch, Yaw (deg, Z-Y-X) -> q_nb
* body rate: RATE R, P, Y (deg/s) -> IMU GyrX, GyrY, GyrZ (instance 0, rad/s)
* rate setpoint: RATE RDes, PDes, YDes (deg/s)
* thrust: CTUN ThO (0..1) -> mean motor output
* motors: RCOU C1..C4 (PWM 1000..2000 -> 0..1; ArduPilot QUAD/X numbering is PX4's)
* IMU: IMU instance 0 AccX..Z (m/s^2), GyrX..Z (rad/s)
* airborne: EV events NOT_LANDED (28) -> in air; LAND_COMPLETE (18) or DISARMED (11)
  -> on ground; before the first event, the thrust rule of ``airborne``

A stream the log lacks (no RCOU, no IMU, no RATE, no CTUN) leaves its fields
unknown, with a note; only the state and attitude are required.
``t_s`` counts from the first time-stamped record, ``t_boot_s`` is TimeUS / 1e6.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TelemetryError
from ..frames import quat_from_euler
from ..telemetry.dataflash import read_dataflash_records
from ..telemetry.files import ProgressFn
from .logdata import LogData, build_logdata
from .modes import ModeLog, ardupilot_mode_name
from .zoh import Stream, segment_ids

EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED = 28, 18, 11
_DEG = np.pi / 180.0


def read_dataflash(path: str | Path, *, progress: ProgressFn | None = None) -> LogData:
    """Read an ArduPilot DataFlash log (.bin or .bin.xz) into ``LogData``."""
    path = Path(path)
    rec = read_dataflash_records(path)
    if progress is not None:
        progress(0.9)
    stats: dict[str, Any] = dict(rec.stats)
    notes = list(rec.notes)
    raw = dict(rec.streams)
    kf_name = "XKF1" if len(raw.get("XKF1", {}).get("TimeUS", ())) else "NKF1"
    s = {k: Stream(v["TimeUS"], v, k, stats) for k, v in raw.items()}
    kf, att = s[kf_name], s["ATT"]
    if not len(kf) or not len(att):
        missing = [k for k, v in (("XKF1/NKF1", kf), ("ATT", att)) if not len(v)]
        raise TelemetryError(f"{path}: DataFlash log lacks {', '.join(missing)} "
                             f"(read {stats.get('records_read', 0)} records)")
    t_us = kf.t_us
    n = len(t_us)
    sdt = kf.dt_us if np.isfinite(kf.dt_us) and kf.dt_us > 0 else 1e5
    pv = np.stack([kf.col(f) for f in ("PN", "PE", "PD", "VN", "VE", "VD")], axis=1)
    ok = np.all(np.isfinite(pv), axis=1)
    stats["state_non_finite"] = int((~ok).sum())
    ia, ok_a = att.at(t_us, sdt)
    rpy = np.stack([att.col(f) for f in ("Roll", "Pitch", "Yaw")], axis=1)[ia] * _DEG
    with np.errstate(invalid="ignore"):
        q = quat_from_euler(rpy[:, 0], rpy[:, 1], rpy[:, 2]).reshape(n, 4) if n else np.zeros((0, 4))
        q = np.where(q[:, :1] < 0, -q, q)  # w >= 0, as the MAVLink aligner
    ok_a &= np.all(np.isfinite(q), axis=1)
    stats["stale_state"] = int((~ok_a).sum())
    ok &= ok_a

    if len(s["RATE"]):
        r = s["RATE"].hold(("R", "P", "Y", "RDes", "PDes", "YDes"), t_us, sdt) * _DEG
        omega, rsp = r[:, :3], r[:, 3:]
        rate_src = "RATE"
    else:
        omega = s["IMU"].hold(("GyrX", "GyrY", "GyrZ"), t_us, sdt)
        rsp = np.full((n, 3), np.nan)
        rate_src = "IMU"
        notes.append("no RATE: body rate from IMU GyrX..Z, rate setpoint unknown")
    ok &= np.all(np.isfinite(omega), axis=1)
    if len(s["IMU"]):
        i_imu, ok_imu = s["IMU"].at(t_us, sdt)
        imu = np.where(ok_imu[:, None], np.stack([s["IMU"].col(f) for f in ("AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ")], axis=1)[i_imu], np.nan)
        imu_t = np.where(ok_imu, s["IMU"].t_us[i_imu] * 1e-6, np.nan)
        bad_imu = ok_imu & ~np.isfinite(imu).all(axis=1)
        if bad_imu.any():  # the IMU groups treat these as missing (neutral, counted); say so here too
            stats["imu_non_finite"] = int(bad_imu.sum())
            notes.append(f"{int(bad_imu.sum())} samples paired with an IMU record holding NaN/inf: their IMU fields are unknown")
    else:
        imu = np.full((n, 6), np.nan)
        imu_t = np.full(n, np.nan)
        notes.append("no IMU: IMU fields unknown")
    rc = s["RCOU"].hold(("C1", "C2", "C3", "C4"), t_us, sdt)
    with np.errstate(invalid="ignore"):
        motors = np.where(rc > 0, np.clip((rc - 1000.0) / 1000.0, 0.0, 1.0), np.nan)
    if not len(s["RCOU"]):
        notes.append("no RCOU: motor outputs unknown")
    thrust = s["CTUN"].hold(("ThO",), t_us, sdt)[:, 0]
    if not len(s["CTUN"]):
        notes.append("no CTUN: thrust from the mean motor output")
    fill = ~np.isfinite(thrust) & np.all(np.isfinite(motors), axis=1)
    thrust[fill] = motors[fill].mean(axis=1)
    stats["stale_control"] = int((ok & ~np.isfinite(thrust)).sum())
    ok &= np.isfinite(thrust)

    in_air = np.full(n, -1, dtype=np.int64)
    ev = raw.get("EV", {})
    if len(ev.get("TimeUS", ())):
        et = np.asarray(ev["TimeUS"], dtype=np.int64)
        eid = np.asarray(ev["Id"]).astype(np.int64)
        rel = np.isin(eid, (EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED))
        et, eid = et[rel], eid[rel]
        order = np.argsort(et, kind="stable")
        et, eid = et[order], eid[order]
        if len(et):
            i = np.searchsorted(et, t_us, side="right") - 1
            state = (eid == EV_NOT_LANDED).astype(np.int64)
            in_air = np.where(i >= 0, state[np.clip(i, 0, None)], -1)

    segment, dt = segment_ids(t_us, ok, (), stats)
    tk = t_us[ok]
    t0 = rec.t_first_us if rec.t_first_us is not None else (int(tk[0]) if len(tk) else 0)
    modes = ModeLog()
    if len(s["MODE"]):
        modes.extend((s["MODE"].t_us - t0) * 1e-6, s["MODE"].col("Mode"),
                     lambda m: ardupilot_mode_name(m, rec.vehicle_type))
    arrays = {
        "t_s": (tk - t0) * 1e-6, "t_boot_s": tk * 1e-6, "dt_s": dt,
        "pos_ned_m": pv[ok, :3], "vel_ned_m_s": pv[ok, 3:], "q_nb": q[ok], "omega_frd_rad_s": omega[ok],
        "thrust": thrust[ok], "motors": motors[ok], "rate_sp_frd_rad_s": rsp[ok], "segment": segment,
        "att_t_boot_s": att.t_us[ia][ok] * 1e-6,
        "accel_frd_m_s2": imu[ok, :3], "gyro_frd_rad_s": imu[ok, 3:], "imu_t_boot_s": imu_t[ok],
    }
    stats["segments"] = int(segment.max() + 1) if len(segment) else 0
    stats["rate_source"] = rate_src
    if progress is not None:
        progress(1.0)
    data = build_logdata(
        arrays, in_air=in_air[ok], armed=None, estimator_t_s=[], estimator_test_ratios=np.zeros((0, 6)),
        stats=stats, t0_unix_s=float("nan"), source=path, kind="dataflash", autopilot="ardupilot", notes=notes,
        vehicle_type=rec.vehicle_type, state_stream=kf_name,
    )
    data.flight_modes = modes.changes
    return data
