"""PX4 ULog records -> aligned samples, by zero-order hold on ``vehicle_local_position``.

The timeline is ``vehicle_local_position`` (instance 0); every other topic is
held at those times (``zoh``).  Fields and fallbacks (first available wins):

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
* IMU: sensor_combined accelerometer_m_s2[0..2], gyro_rad[0..2] and its timestamp
* estimator resets: vehicle_local_position xy/z/vxy/vz_reset_counter, summed (each unwrapped: uint8)
* estimator flags: estimator_status solution_status_flags
* airborne: vehicle_land_detected landed == false; armed: vehicle_status arming_state == 2
* flight modes: vehicle_status nav_state changes (``modes``)
* estimator test ratios: estimator_status (instance 0) vel, pos, hgt, mag, hagl, tas test ratios
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TelemetryError
from ..telemetry.files import ProgressFn, xz_notes
from ..telemetry.ulog import read_ulog_records
from .logdata import LogData, build_logdata
from .modes import ModeLog, px4_nav_state_name
from .zoh import Stream, segment_ids

ARMING_STATE_ARMED = 2
STATE_TOPIC = "vehicle_local_position"
RESET_COUNTERS = ("xy_reset_counter", "z_reset_counter", "vxy_reset_counter", "vz_reset_counter")


def _unwrapped(counter: np.ndarray, modulo: int = 256) -> np.ndarray:
    c = np.asarray(counter, dtype=float)
    if len(c) < 2:
        return c
    return c[0] + np.concatenate(([0.0], np.cumsum(np.mod(np.diff(c), modulo))))


def read_ulog(path: str | Path, *, progress: ProgressFn | None = None) -> LogData:
    """Read a PX4 ULog (or .ulg.xz) into ``LogData`` (see the module docstring for the fields)."""
    path = Path(path)
    rec = read_ulog_records(path)
    if progress is not None:
        progress(0.7)
    stats: dict[str, Any] = dict(rec.stats)
    stats["file_corruption"] = rec.file_corruption
    stats["logger_dropouts"] = len(rec.dropouts_us)
    notes: list[str] = xz_notes(stats)
    if rec.file_corruption:
        notes.append("pyulog reported file corruption: damaged data were skipped")
    if stats.get("truncated_tail_bytes") and not stats.get("xz_truncated"):  # a cut .xz stream is said as such
        notes.append(f"truncated tail: the log ends inside its last message ({stats['truncated_tail_bytes']} bytes of it): "
                     "written until power-off, or cut short")
    topics = {name: Stream(d["timestamp"], d, name, stats) for name, d in rec.topics.items()}
    start_us = rec.start_us

    pos = topics.get(STATE_TOPIC)
    att = topics.get("vehicle_attitude")
    missing = [n for n, t in ((STATE_TOPIC, pos), ("vehicle_attitude", att)) if t is None or not len(t)]
    if missing:
        found = ", ".join(sorted(topics)) or "none"
        said = rec.stats.get("reader_messages", [])
        why = "".join(f"; {n}" for n in notes)  # the damage that lost them (the corruption flag, a cut)
        if said:
            why += f" (pyulog: {'; '.join(said[:2])})"
        raise TelemetryError(f"{path}: ULog lacks required topics {', '.join(missing)} (found: {found}){why}")

    t_us = pos.t_us
    n = len(t_us)
    state_dt = pos.dt_us if np.isfinite(pos.dt_us) else 1e5
    if not pos.has("x", "y", "z", "vx", "vy", "vz") or not att.has(*(f"q[{i}]" for i in range(4))):
        raise TelemetryError(f"{path}: {STATE_TOPIC} / vehicle_attitude lack position, velocity or quaternion fields")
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
    omega = None
    rate_src = None
    for name, fields in (("vehicle_angular_velocity", ("xyz[0]", "xyz[1]", "xyz[2]")),
                         ("vehicle_attitude", ("rollspeed", "pitchspeed", "yawspeed")),
                         ("sensor_combined", ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"))):
        tp = topics.get(name)
        if tp is not None and tp.has(*fields):
            omega = tp.hold(fields, t_us, state_dt)
            rate_src = name
            break
    if omega is None:
        raise TelemetryError(f"{path}: no body-rate topic (vehicle_angular_velocity, vehicle_attitude rates, sensor_combined)")
    if rate_src == "sensor_combined":
        notes.append("body rate from sensor_combined.gyro_rad (not bias-corrected): no vehicle_angular_velocity in the log")
    ok &= np.all(np.isfinite(omega), axis=1)

    # Motors
    motors = np.full((n, 4), np.nan)
    am = topics.get("actuator_motors")
    ao = topics.get("actuator_outputs")
    if am is not None and am.has(*(f"control[{i}]" for i in range(4))):
        motors = am.hold(tuple(f"control[{k}]" for k in range(4)), t_us, state_dt)
    elif ao is not None and ao.has(*(f"output[{i}]" for i in range(4))):
        raw = ao.hold(tuple(f"output[{k}]" for k in range(4)), t_us, state_dt)
        with np.errstate(invalid="ignore"):
            if np.nanmax(np.abs(np.stack([ao.col(f"output[{k}]") for k in range(4)]))) > 2.0:  # PWM microseconds
                raw = np.where(raw > 0, np.clip((raw - 1000.0) / 1000.0, 0.0, 1.0), np.nan)
            else:
                raw = np.clip(raw, 0.0, 1.0)
        motors = raw
    else:
        notes.append("no actuator_motors / actuator_outputs: motor outputs unknown")

    # Thrust
    thrust = np.full(n, np.nan)
    thrust_src = []
    for name, f, sign in (("vehicle_thrust_setpoint", "xyz[2]", -1.0), ("vehicle_rates_setpoint", "thrust_body[2]", -1.0),
                          ("vehicle_rates_setpoint", "thrust", 1.0), ("actuator_controls_0", "control[3]", 1.0)):
        tp = topics.get(name)
        if tp is None or not tp.has(f):
            continue
        val = sign * tp.hold((f,), t_us, state_dt)[:, 0]
        fill = np.isnan(thrust) & np.isfinite(val)
        if fill.any():
            thrust[fill] = val[fill]
            thrust_src.append(f"{name}.{f}")
    fill = np.isnan(thrust) & np.all(np.isfinite(motors), axis=1)
    if fill.any():
        thrust[fill] = motors[fill].mean(axis=1)
        thrust_src.append("mean motor output")
    stats["stale_control"] = int((ok & ~np.isfinite(thrust)).sum())
    stats["stale_state"] = int((~ok_a).sum())
    ok &= np.isfinite(thrust)

    vr = topics.get("vehicle_rates_setpoint")
    rsp = vr.hold(("roll", "pitch", "yaw"), t_us, state_dt) if vr is not None else np.full((n, 3), np.nan)

    # IMU (sensor_combined: calibrated, no estimator bias correction)
    sc = topics.get("sensor_combined")
    acc_f = ("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]")
    gyr_f = ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")
    if sc is not None and sc.has(*acc_f, *gyr_f):
        i_imu, ok_imu = sc.at(t_us, state_dt)
        accel = np.where(ok_imu[:, None], np.stack([sc.col(f) for f in acc_f], axis=1)[i_imu], np.nan)
        gyro = np.where(ok_imu[:, None], np.stack([sc.col(f) for f in gyr_f], axis=1)[i_imu], np.nan)
        imu_t = np.where(ok_imu, sc.t_us[i_imu] * 1e-6, np.nan)
    else:
        accel = gyro = np.full((n, 3), np.nan)
        imu_t = np.full(n, np.nan)
        notes.append("no sensor_combined: IMU fields unknown")
    if pos.has(*RESET_COUNTERS):
        resets = sum(_unwrapped(pos.col(c)) for c in RESET_COUNTERS)
    else:
        resets = np.full(n, np.nan)
    es = topics.get("estimator_status")
    flags = np.full(n, -1, dtype=np.int64)
    if es is not None and es.has("solution_status_flags"):
        fl = es.hold(("solution_status_flags",), t_us, state_dt)[:, 0]
        flags = np.where(np.isfinite(fl), np.nan_to_num(fl, nan=-1), -1).astype(np.int64)

    # Airborne / armed (per state sample; -1 before the first report)
    ld = topics.get("vehicle_land_detected")
    in_air = (1 - ld.latest(t_us, "landed", missing=1)).astype(np.int64) if ld is not None and ld.has("landed") else None
    if in_air is not None:
        in_air[np.searchsorted(ld.t_us, t_us, side="right") == 0] = -1
    vs = topics.get("vehicle_status")
    armed = None
    if vs is not None and vs.has("arming_state"):
        st = vs.latest(t_us, "arming_state", missing=-1)
        armed = np.where(st < 0, -1, (st == ARMING_STATE_ARMED).astype(np.int64))
    modes = ModeLog()
    if vs is not None and vs.has("nav_state"):
        modes.extend((vs.t_us - start_us) * 1e-6, vs.col("nav_state"), px4_nav_state_name)

    keep = ok
    stats["state_messages"] = n
    segment, dt = segment_ids(t_us, keep, rec.dropouts_us, stats)
    tk = t_us[keep]
    arrays = {
        "t_s": (tk - start_us) * 1e-6,
        "t_boot_s": tk * 1e-6,
        "dt_s": dt,
        "pos_ned_m": pv[keep, :3],
        "vel_ned_m_s": pv[keep, 3:],
        "q_nb": q[keep],
        "omega_frd_rad_s": omega[keep],
        "thrust": thrust[keep],
        "motors": motors[keep],
        "rate_sp_frd_rad_s": rsp[keep],
        "segment": segment,
        "att_t_boot_s": att.t_us[ia][keep] * 1e-6,
        "accel_frd_m_s2": accel[keep],
        "gyro_frd_rad_s": gyro[keep],
        "imu_t_boot_s": imu_t[keep],
        "est_reset_count": np.asarray(resets, dtype=float)[keep],
        "est_flags": flags[keep],
    }
    stats["segments"] = int(segment.max() + 1) if len(segment) else 0
    if "xy_valid" in pos.data and len(pos.data["xy_valid"]) and not np.any(pos.data["xy_valid"]):
        notes.append("vehicle_local_position.xy_valid is false throughout: horizontal position is dead-reckoned")
    if thrust_src:
        stats["thrust_source"] = ", ".join(thrust_src)
    stats["rate_source"] = rate_src

    est_t = np.zeros(0)
    est_r = np.zeros((0, 6))
    cols = ("vel_test_ratio", "pos_test_ratio", "hgt_test_ratio", "mag_test_ratio", "hagl_test_ratio", "tas_test_ratio")
    if es is not None and es.has(*cols):
        est_t = (es.t_us - start_us) * 1e-6
        est_r = np.stack([es.col(c) for c in cols], axis=1)
    if progress is not None:
        progress(1.0)
    data = build_logdata(
        arrays,
        in_air=None if in_air is None else in_air[keep],
        armed=None if armed is None else armed[keep],
        estimator_t_s=est_t, estimator_test_ratios=est_r, stats=stats,
        t0_unix_s=start_us * 1e-6, source=path, kind="ulog", autopilot="px4", notes=notes,
        missing=None, vehicle_type=rec.vehicle_type, state_stream=STATE_TOPIC,
    )
    data.flight_modes = modes.changes
    return data
