"""ArduPilot DataFlash (.bin, .bin.xz) into aligned samples.

Read with pymavlink's DFReader, asking only for the message types below (the
others are skipped undecoded).  The timeline is the EKF's XKF1 of core 0
(NKF1 for EKF2 logs): position PN, PE, PD (m) and velocity VN, VE, VD (m/s),
NED.  Every other message is sampled at those times by zero-order hold (latest
at or before), if no older than three intervals of the state or of its own
stream:

* attitude: ATT Roll, Pitch, Yaw (deg, Z-Y-X) -> q_nb
* body rate: RATE R, P, Y (deg/s) -> IMU GyrX, GyrY, GyrZ (instance 0, rad/s)
* rate setpoint: RATE RDes, PDes, YDes (deg/s)
* thrust: CTUN ThO (0..1) -> mean motor output
* motors: RCOU C1..C4 (PWM 1000..2000 -> 0..1; ArduPilot QUAD/X numbering is PX4's)
* airborne: EV events NOT_LANDED (28) -> in air; LAND_COMPLETE (18) or DISARMED (11)
  -> on ground; before the first event, the thrust rule of ``logs.airborne_mask``

``t_s`` counts from the first time-stamped message, ``t_boot_s`` is TimeUS / 1e6.
"""

from __future__ import annotations

import contextlib
import io
import logging
from pathlib import Path
from typing import Any

import numpy as np

from ..alignment import _quat_from_euler
from ..errors import TelemetryError
from .logs import LogData, ProgressFn, build_logdata, monotonic_keep, plain_file

log = logging.getLogger(__name__)

TYPES = ("ATT", "RATE", "XKF1", "NKF1", "CTUN", "RCOU", "IMU", "EV")
EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED = 28, 18, 11
GAP_FACTOR = 3.0
MAX_AGE_INTERVALS = 3.0
_DEG = np.pi / 180.0


class _Stream:
    def __init__(self, t_us: list[int], rows: list[tuple], name: str, stats: dict[str, Any]) -> None:
        t = np.asarray(t_us, dtype=np.int64)
        v = np.asarray(rows, dtype=float).reshape(len(t), -1)
        keep = monotonic_keep(t)  # drop damaged, duplicated and out-of-order stamps
        if (~keep).any():
            stats[f"{name}_dropped_non_increasing"] = int((~keep).sum())
        self.t_us, self.v = t[keep], v[keep]
        d = np.diff(self.t_us)
        self.dt_us = float(np.median(d)) if d.size else 0.0

    def at(self, t_us: np.ndarray, state_dt_us: float) -> tuple[np.ndarray, np.ndarray]:
        if not len(self.t_us):
            return np.full((len(t_us), 1), np.nan), np.zeros(len(t_us), dtype=bool)
        i = np.searchsorted(self.t_us, t_us, side="right") - 1
        ok = i >= 0
        i = np.clip(i, 0, None)
        ok &= (t_us - self.t_us[i]) <= MAX_AGE_INTERVALS * max(state_dt_us, self.dt_us)
        return self.v[i], ok


def read_dataflash(path: str | Path, *, progress: ProgressFn | None = None) -> LogData:
    """Read an ArduPilot DataFlash log (.bin or .bin.xz) into ``LogData``."""
    from pymavlink import mavutil

    path = Path(path)
    stats: dict[str, Any] = {}
    with plain_file(path, stats) as plain:
        name = str(plain)
        if not name.lower().endswith(".bin"):
            raise TelemetryError(f"{path}: DataFlash logs must be named .bin")
        junk = io.StringIO()  # DFReader prints every skipped byte ("bad header"); count them instead
        try:
            with contextlib.redirect_stderr(junk):
                conn = mavutil.mavlink_connection(name)
        except Exception as exc:
            raise TelemetryError(f"{path}: pymavlink cannot read it as DataFlash ({type(exc).__name__}: {exc})") from exc
        cols: dict[str, tuple[list[int], list[tuple]]] = {k: ([], []) for k in ("ATT", "RATE", "KF1", "CTUN", "RCOU", "IMU")}
        ev_t: list[int] = []
        ev_id: list[int] = []
        t_first: int | None = None
        n = errors = 0
        while True:
            try:
                with contextlib.redirect_stderr(junk):
                    m = conn.recv_match(type=list(TYPES))
            except Exception as exc:  # a damaged record pymavlink could not skip by itself
                errors += 1
                if errors <= 3:
                    log.warning("%s: skipping a damaged record (%s)", path, exc)
                if errors > 10000:
                    break
                continue
            if m is None:
                break
            n += 1
            try:
                t = int(m.TimeUS)
                typ = m.get_type()
                if t_first is None:
                    t_first = t
                if typ == "ATT":
                    cols["ATT"][0].append(t); cols["ATT"][1].append((m.Roll, m.Pitch, m.Yaw))
                elif typ == "RATE":
                    cols["RATE"][0].append(t); cols["RATE"][1].append((m.R, m.P, m.Y, m.RDes, m.PDes, m.YDes))
                elif typ in ("XKF1", "NKF1"):
                    if getattr(m, "C", 0) == 0:
                        cols["KF1"][0].append(t); cols["KF1"][1].append((m.PN, m.PE, m.PD, m.VN, m.VE, m.VD))
                elif typ == "CTUN":
                    cols["CTUN"][0].append(t); cols["CTUN"][1].append((m.ThO,))
                elif typ == "RCOU":
                    cols["RCOU"][0].append(t); cols["RCOU"][1].append((m.C1, m.C2, m.C3, m.C4))
                elif typ == "IMU":
                    if getattr(m, "I", 0) == 0:
                        cols["IMU"][0].append(t); cols["IMU"][1].append((m.GyrX, m.GyrY, m.GyrZ))
                elif typ == "EV":
                    ev_t.append(t); ev_id.append(int(m.Id))
            except (AttributeError, TypeError, ValueError):
                stats["malformed_records"] = stats.get("malformed_records", 0) + 1
        stats["records_read"] = n
        stats["bad_header_bytes_skipped"] = junk.getvalue().count("bad header")
        stats["decode_errors"] = errors
    if progress is not None:
        progress(0.9)
    s = {k: _Stream(v[0], v[1], k, stats) for k, v in cols.items()}
    kf, att = s["KF1"], s["ATT"]
    if not len(kf.t_us) or not len(att.t_us):
        missing = [k for k, v in (("XKF1/NKF1", kf), ("ATT", att)) if not len(v.t_us)]
        raise TelemetryError(f"{path}: DataFlash log lacks {', '.join(missing)} (read {n} records of {', '.join(TYPES)})")
    t_us = kf.t_us
    sdt = kf.dt_us or 1e5
    pv = kf.v
    ok = np.all(np.isfinite(pv), axis=1)
    stats["state_non_finite"] = int((~ok).sum())
    a, ok_a = att.at(t_us, sdt)
    q = np.array([_quat_from_euler(r * _DEG, p * _DEG, y * _DEG) for r, p, y in a]) if len(a) else np.zeros((0, 4))
    ok_a &= np.all(np.isfinite(q), axis=1)
    stats["stale_state"] = int((~ok_a).sum())
    ok &= ok_a
    r, ok_r = s["RATE"].at(t_us, sdt)
    if s["RATE"].v.shape[0]:
        omega = np.where(ok_r[:, None], r[:, :3] * _DEG, np.nan)
        rsp = np.where(ok_r[:, None], r[:, 3:6] * _DEG, np.nan)
        rate_src = "RATE"
    else:
        g, ok_g = s["IMU"].at(t_us, sdt)
        omega = np.where(ok_g[:, None], g, np.nan) if g.shape[1] == 3 else np.full((len(t_us), 3), np.nan)
        rsp = np.full((len(t_us), 3), np.nan)
        rate_src = "IMU"
    ok &= np.all(np.isfinite(omega), axis=1)
    rc, ok_m = s["RCOU"].at(t_us, sdt)
    if rc.shape[1] == 4:
        motors = np.where(ok_m[:, None] & (rc > 0), np.clip((rc - 1000.0) / 1000.0, 0.0, 1.0), np.nan)
    else:
        motors = np.full((len(t_us), 4), np.nan)
    th, ok_t = s["CTUN"].at(t_us, sdt)
    thrust = np.where(ok_t, th[:, 0], np.nan)
    fill = ~np.isfinite(thrust) & np.all(np.isfinite(motors), axis=1)
    thrust[fill] = motors[fill].mean(axis=1)
    stats["stale_control"] = int((ok & ~np.isfinite(thrust)).sum())
    ok &= np.isfinite(thrust)

    in_air = np.full(len(t_us), -1, dtype=np.int64)
    if ev_t:
        et = np.asarray(ev_t, dtype=np.int64)
        eid = np.asarray(ev_id)
        rel = np.isin(eid, (EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED))
        et, eid = et[rel], eid[rel]
        order = np.argsort(et, kind="stable")
        et, eid = et[order], eid[order]
        if len(et):
            i = np.searchsorted(et, t_us, side="right") - 1
            state = (eid == EV_NOT_LANDED).astype(np.int64)
            in_air = np.where(i >= 0, state[np.clip(i, 0, None)], -1)

    tk = t_us[ok]
    kept = np.flatnonzero(ok)
    seg_start = np.zeros(len(tk), dtype=bool)
    if len(tk):
        seg_start[0] = True
        seg_start[1:] |= np.diff(kept) > 1
        d = np.diff(tk).astype(float)
        gap = np.zeros(len(tk), dtype=bool)
        if d.size:
            gap[1:] = d > GAP_FACTOR * float(np.median(d))
        stats["gaps"] = int(gap.sum())
        seg_start |= gap
    segment = np.cumsum(seg_start) - 1
    t0 = t_first if t_first is not None else (int(tk[0]) if len(tk) else 0)
    dt = np.full(len(tk), np.nan)
    dt[1:] = np.diff(tk) * 1e-6
    dt[seg_start] = np.nan
    arrays = {
        "t_s": (tk - t0) * 1e-6, "t_boot_s": tk * 1e-6, "dt_s": dt,
        "pos_ned_m": pv[ok, :3], "vel_ned_m_s": pv[ok, 3:], "q_nb": q[ok], "omega_frd_rad_s": omega[ok],
        "thrust": thrust[ok], "motors": motors[ok], "rate_sp_frd_rad_s": rsp[ok], "segment": segment.astype(np.int64),
        "att_t_boot_s": att.t_us[np.clip(np.searchsorted(att.t_us, t_us, side="right") - 1, 0, None)][ok] * 1e-6,
    }
    stats["segments"] = int(segment.max() + 1) if len(segment) else 0
    stats["rate_source"] = rate_src
    notes = []
    if errors:
        notes.append(f"{errors} damaged records skipped")
    if stats["bad_header_bytes_skipped"]:
        notes.append(f"{stats['bad_header_bytes_skipped']} bytes of damaged records skipped (DFReader resynchronised)")
    if progress is not None:
        progress(1.0)
    return build_logdata(
        arrays, in_air=in_air[ok], armed=None, estimator_t_s=[], estimator_test_ratios=np.zeros((0, 6)),
        stats=stats, t0_unix_s=float("nan"), source=path, kind="dataflash", autopilot="ardupilot", notes=notes,
    )
