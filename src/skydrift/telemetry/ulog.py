"""PX4 ULog (.ulg, .ulg.xz) into aligned samples, vectorised with numpy.

The timeline is ``vehicle_local_position`` (instance 0): the full state is only
new when position and velocity are.  Every other topic is sampled at those
times by zero-order hold (its latest message at or before the state time),
and only if that message is fresh: no older than three intervals of the state
or of that topic, whichever is longer.  No value is interpolated, no time
stamp smoothed.  Fields and fallbacks (first available wins):

* position, velocity: vehicle_local_position x, y, z, vx, vy, vz (NED, m, m/s)
* attitude: vehicle_attitude q[0..3] (w, x, y, z, body FRD -> NED)
* body rate: vehicle_angular_velocity xyz -> vehicle_attitude roll/pitch/yawspeed
  (PX4 <= 1.9) -> sensor_combined gyro_rad (no bias correction)
* thrust: -vehicle_thrust_setpoint xyz[2] -> -vehicle_rates_setpoint thrust_body[2]
  -> vehicle_rates_setpoint thrust (old) -> actuator_controls_0 control[3]
  -> mean of the motor outputs
* motors: actuator_motors control[0..3] (0..1) -> actuator_outputs output[0..3]
  (PWM 1000..2000 -> 0..1)
* rate setpoint: vehicle_rates_setpoint roll, pitch, yaw (rad/s)
* airborne: vehicle_land_detected landed == false; armed: vehicle_status arming_state == 2
* estimator test ratios: estimator_status (instance 0) vel, pos, hgt, mag, hagl, tas test ratios

Gaps (a state interval over three nominal intervals) and logger dropouts
(pyulog ``dropouts``) start a new segment.  pyulog's corruption flag and the
number of dropped or duplicated state messages are in ``stats``.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TelemetryError
from .logs import LogData, ProgressFn, build_logdata, decompress_xz, monotonic_keep

log = logging.getLogger(__name__)

TOPICS = (
    "vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity", "vehicle_thrust_setpoint",
    "vehicle_torque_setpoint", "actuator_motors", "actuator_outputs", "actuator_controls_0",
    "vehicle_rates_setpoint", "sensor_combined", "estimator_status", "vehicle_land_detected", "vehicle_status",
)
GAP_FACTOR = 3.0
MAX_AGE_INTERVALS = 3.0
ARMING_STATE_ARMED = 2


class _Topic:
    """One ULog topic (instance 0) with strictly increasing timestamps."""

    def __init__(self, data: dict[str, NDArray], name: str, stats: dict[str, Any]) -> None:
        t = np.asarray(data["timestamp"], dtype=np.int64)
        keep = monotonic_keep(t)  # drop damaged, duplicated and out-of-order stamps
        dropped = int((~keep).sum())
        if dropped:
            stats[f"{name}_dropped_non_increasing"] = dropped
        self.name = name
        self.t_us = t[keep]
        self.data = {k: np.asarray(v)[keep] for k, v in data.items()}
        d = np.diff(self.t_us)
        self.dt_us = float(np.median(d)) if d.size else np.inf

    def has(self, *fields: str) -> bool:
        return all(f in self.data for f in fields)

    def col(self, f: str) -> NDArray[np.float64]:
        return np.asarray(self.data[f], dtype=float)

    def at(self, t_us: NDArray[np.int64], state_dt_us: float) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Index of the latest message at or before each time, and whether it is fresh."""
        idx = np.searchsorted(self.t_us, t_us, side="right") - 1
        ok = idx >= 0
        idx = np.clip(idx, 0, None)
        max_age = MAX_AGE_INTERVALS * max(state_dt_us, self.dt_us if np.isfinite(self.dt_us) else 0.0)
        ok &= (t_us - self.t_us[idx]) <= max_age
        return idx, ok


def _load(path: Path, stats: dict[str, Any]):
    from pyulog import ULog

    src: Any = str(path)
    if path.name.lower().endswith(".xz"):
        src = io.BytesIO(decompress_xz(path, stats))
    try:
        return ULog(src, message_name_filter_list=list(TOPICS))
    except Exception as exc:  # pyulog raises various errors on a damaged header/definitions
        raise TelemetryError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from exc


def read_ulog(path: str | Path, *, progress: ProgressFn | None = None) -> LogData:
    """Read a PX4 ULog (or .ulg.xz) into ``LogData`` (see module docstring for the fields)."""
    path = Path(path)
    stats: dict[str, Any] = {}
    ulog = _load(path, stats)
    if progress is not None:
        progress(0.7)
    stats["file_corruption"] = bool(getattr(ulog, "file_corruption", False))
    dropouts = list(getattr(ulog, "dropouts", []))
    stats["logger_dropouts"] = len(dropouts)
    notes: list[str] = []
    if stats["file_corruption"]:
        notes.append("pyulog reported file corruption: damaged data were skipped")
    topics: dict[str, _Topic] = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name in TOPICS and len(d.data.get("timestamp", ())):
            topics[d.name] = _Topic(d.data, d.name, stats)
    start_us = int(ulog.start_timestamp)

    pos = topics.get("vehicle_local_position")
    att = topics.get("vehicle_attitude")
    missing = [n for n, t in (("vehicle_local_position", pos), ("vehicle_attitude", att)) if t is None]
    if missing:
        found = ", ".join(sorted(topics)) or "none"
        raise TelemetryError(f"{path}: ULog lacks required topics {', '.join(missing)} (found: {found})")

    t_us = pos.t_us
    n = len(t_us)
    state_dt = pos.dt_us if np.isfinite(pos.dt_us) else 1e5
    pv = np.stack([pos.col(f) for f in ("x", "y", "z", "vx", "vy", "vz")], axis=1)
    ok = np.all(np.isfinite(pv), axis=1)
    stats["state_non_finite"] = int((~ok).sum())

    ia, ok_a = att.at(t_us, state_dt)
    q = np.stack([att.col(f"q[{i}]") for i in range(4)], axis=1)[ia]
    qn = np.linalg.norm(q, axis=1)
    good_q = np.isfinite(qn) & (np.abs(qn - 1.0) < 0.1)
    q = q / np.where(good_q, qn, 1.0)[:, None]
    q = np.where(q[:, :1] < 0, -q, q)
    ok_a &= good_q
    ok &= ok_a

    # Body rate
    omega = np.full((n, 3), np.nan)
    rate_src = None
    for name, fields in (("vehicle_angular_velocity", ("xyz[0]", "xyz[1]", "xyz[2]")),
                         ("vehicle_attitude", ("rollspeed", "pitchspeed", "yawspeed")),
                         ("sensor_combined", ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"))):
        tp = topics.get(name)
        if tp is not None and tp.has(*fields):
            i, okr = tp.at(t_us, state_dt)
            omega = np.where(okr[:, None], np.stack([tp.col(f) for f in fields], axis=1)[i], np.nan)
            rate_src = name
            break
    if rate_src is None:
        raise TelemetryError(f"{path}: no body-rate topic (vehicle_angular_velocity, vehicle_attitude rates, sensor_combined)")
    if rate_src == "sensor_combined":
        notes.append("body rate from sensor_combined.gyro_rad (not bias-corrected): no vehicle_angular_velocity in the log")
    ok &= np.all(np.isfinite(omega), axis=1)

    # Motors
    motors = np.full((n, 4), np.nan)
    am = topics.get("actuator_motors")
    ao = topics.get("actuator_outputs")
    if am is not None and am.has(*(f"control[{i}]" for i in range(4))):
        i, okm = am.at(t_us, state_dt)
        motors = np.where(okm[:, None], np.stack([am.col(f"control[{k}]") for k in range(4)], axis=1)[i], np.nan)
    elif ao is not None and ao.has(*(f"output[{i}]" for i in range(4))):
        i, okm = ao.at(t_us, state_dt)
        raw = np.stack([ao.col(f"output[{k}]") for k in range(4)], axis=1)
        if np.nanmax(np.abs(raw)) > 2.0:  # PWM microseconds
            raw = np.where(raw > 0, np.clip((raw - 1000.0) / 1000.0, 0.0, 1.0), np.nan)
        else:
            raw = np.clip(raw, 0.0, 1.0)
        motors = np.where(okm[:, None], raw[i], np.nan)

    # Thrust
    thrust = np.full(n, np.nan)
    thrust_src = []
    candidates = (
        ("vehicle_thrust_setpoint", "xyz[2]", -1.0),
        ("vehicle_rates_setpoint", "thrust_body[2]", -1.0),
        ("vehicle_rates_setpoint", "thrust", 1.0),
        ("actuator_controls_0", "control[3]", 1.0),
    )
    for name, f, sign in candidates:
        tp = topics.get(name)
        if tp is None or not tp.has(f):
            continue
        i, okt = tp.at(t_us, state_dt)
        val = np.where(okt, sign * tp.col(f)[i], np.nan)
        fill = np.isnan(thrust) & np.isfinite(val)
        if fill.any():
            thrust[fill] = val[fill]
            thrust_src.append(f"{name}.{f}")
    fill = np.isnan(thrust) & np.all(np.isfinite(motors), axis=1)
    if fill.any():
        thrust[fill] = motors[fill].mean(axis=1)
        thrust_src.append("mean motor output")
    no_ctrl = ok & ~np.isfinite(thrust)
    stats["stale_control"] = int(no_ctrl.sum())
    stats["stale_state"] = int((~ok_a).sum())
    ok &= np.isfinite(thrust)

    # Rate setpoint
    rsp = np.full((n, 3), np.nan)
    vr = topics.get("vehicle_rates_setpoint")
    if vr is not None and vr.has("roll", "pitch", "yaw"):
        i, oks = vr.at(t_us, state_dt)
        rsp = np.where(oks[:, None], np.stack([vr.col(f) for f in ("roll", "pitch", "yaw")], axis=1)[i], np.nan)

    # Airborne / armed (per state sample; -1 before the first report)
    in_air = None
    ld = topics.get("vehicle_land_detected")
    if ld is not None and ld.has("landed"):
        i = np.searchsorted(ld.t_us, t_us, side="right") - 1
        in_air = np.where(i >= 0, 1 - ld.col("landed")[np.clip(i, 0, None)].astype(np.int64), -1)
    armed = None
    vs = topics.get("vehicle_status")
    if vs is not None and vs.has("arming_state"):
        i = np.searchsorted(vs.t_us, t_us, side="right") - 1
        armed = np.where(i >= 0, (vs.col("arming_state")[np.clip(i, 0, None)] == ARMING_STATE_ARMED).astype(np.int64), -1)

    # Segments: dropped samples, gaps and logger dropouts break the chain.
    keep = ok
    stats["state_messages"] = n
    tk = t_us[keep]
    seg_start = np.zeros(len(tk), dtype=bool)
    if len(tk):
        seg_start[0] = True
        # a dropped sample between two kept ones is a break
        kept_idx = np.flatnonzero(keep)
        seg_start[1:] |= np.diff(kept_idx) > 1
        d = np.diff(tk).astype(float)
        nominal = float(np.median(d)) if d.size else np.inf
        gap = np.zeros(len(tk), dtype=bool)
        gap[1:] = d > GAP_FACTOR * nominal
        stats["gaps"] = int(gap.sum())
        seg_start |= gap
        if dropouts:
            dts = np.array([int(x.timestamp) for x in dropouts], dtype=np.int64)
            j = np.searchsorted(tk, dts, side="right")  # first sample after each dropout
            j = j[(j > 0) & (j < len(tk))]
            seg_start[j] = True
    segment = np.cumsum(seg_start) - 1
    t_boot = tk * 1e-6
    dt = np.full(len(tk), np.nan)
    dt[1:] = np.diff(t_boot)
    dt[seg_start] = np.nan
    arrays = {
        "t_s": (tk - start_us) * 1e-6,
        "t_boot_s": t_boot,
        "dt_s": dt,
        "pos_ned_m": pv[keep, :3],
        "vel_ned_m_s": pv[keep, 3:],
        "q_nb": q[keep],
        "omega_frd_rad_s": omega[keep],
        "thrust": thrust[keep],
        "motors": motors[keep],
        "rate_sp_frd_rad_s": rsp[keep],
        "segment": segment.astype(np.int64),
        "att_t_boot_s": att.t_us[ia][keep] * 1e-6,
    }
    stats["segments"] = int(segment.max() + 1) if len(segment) else 0
    if "xy_valid" in pos.data and len(pos.data["xy_valid"]) and not np.any(pos.data["xy_valid"]):
        notes.append("vehicle_local_position.xy_valid is false throughout: horizontal position is dead-reckoned")
    if thrust_src:
        stats["thrust_source"] = ", ".join(thrust_src)
    stats["rate_source"] = rate_src

    est_t = np.zeros(0)
    est_r = np.zeros((0, 6))
    es = topics.get("estimator_status")
    cols = ("vel_test_ratio", "pos_test_ratio", "hgt_test_ratio", "mag_test_ratio", "hagl_test_ratio", "tas_test_ratio")
    if es is not None and es.has(*cols):
        est_t = (es.t_us - start_us) * 1e-6
        est_r = np.stack([es.col(c) for c in cols], axis=1)
    if progress is not None:
        progress(1.0)
    return build_logdata(
        arrays,
        in_air=None if in_air is None else in_air[keep],
        armed=None if armed is None else armed[keep],
        estimator_t_s=est_t, estimator_test_ratios=est_r, stats=stats,
        t0_unix_s=start_us * 1e-6, source=path, kind="ulog", autopilot="px4", notes=notes,
        missing=None,
    )
