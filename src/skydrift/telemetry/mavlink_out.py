"""MAVLink 2 output of the simulator, as PX4 streams it to a ground station.

Encodes a ``SimulatedFlight`` with pymavlink's common dialect (system 1, component 1):
per 50 Hz cycle ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ATTITUDE_TARGET,
SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS, HIGHRES_IMU; ESTIMATOR_STATUS at 10 Hz; HEARTBEAT
and EXTENDED_SYS_STATE at 1 Hz.  All packets of a cycle carry the same timestamp,
``epoch + time since boot`` (µs), so the tlog clock and ``time_boot_ms`` agree exactly and
the same seed gives the same bytes.

* ``iter_packets(flight)`` -> (unix_time_us, packet bytes) in send order;
* ``write_tlog(path, packets)``: standard tlog (8-byte big-endian µs timestamp + packet);
* ``stream_udp(packets, url, speed)``: live over ``udpout:HOST:PORT`` at ``speed`` x real time.

Motor outputs go out as PX4 does it: PWM-like values ``1000 + 1000 u`` (us) in
ACTUATOR_OUTPUT_STATUS.actuator (float) and SERVO_OUTPUT_RAW (integer), unused channels 900.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ..sim.sensors import pressure_from_altitude_hpa

log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = 1
# PX4 offboard, armed: base mode custom|stabilize|guided|auto|armed; PX4 main mode 6 = OFFBOARD
_BASE_MODE = 157
_CUSTOM_MODE = 6 << 16
_ESTIMATOR_FLAGS = 1 | 2 | 4 | 8 | 16 | 32 | 256  # attitude, vel h/v, pos h rel/abs, pos v abs, pred pos h abs
_TLOG_STAMP = struct.Struct(">Q")
_HOME_ALT_AMSL_M = 488.0  # altitude of the take-off point above mean sea level (PX4 SITL's default home)


class _Sink:
    """pymavlink needs a file-like object; packets are taken from ``pack`` instead."""

    def write(self, data: bytes) -> None:  # pragma: no cover - never called
        pass


def _encoder() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(_Sink(), srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
    return mav


def iter_packets(flight) -> Iterator[tuple[int, bytes]]:
    """MAVLink 2 packets of ``flight`` in send order as (unix_time_us, bytes)."""
    m = flight._mav
    if not m:
        raise ValueError("this flight carries no MAVLink source data (was it built by simulate()?)")
    mav = _encoder()
    epoch_us = int(flight.meta["epoch_unix_us"])
    boot_us = m["boot_us"].tolist()
    boot_ms = m["boot_ms"].tolist()
    pos, vel, q, w = m["est_pos"].tolist(), m["est_vel"].tolist(), m["est_q"].tolist(), m["est_w"].tolist()
    eul = _euler(m["est_q"]).tolist()
    thrust, rate_sp, q_sp, act = m["thrust"].tolist(), m["rate_sp"].tolist(), m["q_sp"].tolist(), m["act"].tolist()
    imu_acc, imu_gyr = m["imu_acc"].tolist(), m["imu_gyr"].tolist()
    mag = _mag_body(m["true_q"], m["mag_field"]).tolist()
    alt = m["baro_alt"].tolist()
    alt_amsl = m["baro_alt"] + _HOME_ALT_AMSL_M
    pressure = pressure_from_altitude_hpa(alt_amsl).tolist()
    status_at = dict(zip(m["status_idx"].tolist(), m["ratios"].tolist()))
    telem_hz = flight.meta["rates_hz"]["telemetry"]
    seq = 0

    def pack(msg) -> bytes:
        nonlocal seq
        mav.seq = seq
        seq = (seq + 1) % 256
        return msg.pack(mav)

    unused = [900] * 8
    for i in range(len(boot_us)):
        ts = epoch_us + boot_us[i]
        tb = boot_ms[i]
        tu = boot_us[i]
        if i % telem_hz == 0:
            yield ts, pack(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, _BASE_MODE, _CUSTOM_MODE,
                mavlink2.MAV_STATE_ACTIVE, 3))
        r, p_, y = eul[i]
        wx, wy, wz = w[i]
        yield ts, pack(mavlink2.MAVLink_attitude_message(tb, r, p_, y, wx, wy, wz))
        qi = q[i]
        yield ts, pack(mavlink2.MAVLink_attitude_quaternion_message(tb, qi[0], qi[1], qi[2], qi[3], wx, wy, wz, [0.0] * 4))
        pi, vi = pos[i], vel[i]
        yield ts, pack(mavlink2.MAVLink_local_position_ned_message(tb, pi[0], pi[1], pi[2], vi[0], vi[1], vi[2]))
        rs = rate_sp[i]
        yield ts, pack(mavlink2.MAVLink_attitude_target_message(tb, 0, q_sp[i], rs[0], rs[1], rs[2], thrust[i]))
        a = act[i]
        pwm = [int(round(v)) for v in a]
        yield ts, pack(mavlink2.MAVLink_servo_output_raw_message(
            tu & 0xFFFFFFFF, 0, pwm[0], pwm[1], pwm[2], pwm[3], *unused[:4], *unused))
        yield ts, pack(mavlink2.MAVLink_actuator_output_status_message(tu, 16, a + [900.0] * 12 + [0.0] * 16))
        ac, gy, mg = imu_acc[i], imu_gyr[i], mag[i]
        yield ts, pack(mavlink2.MAVLink_highres_imu_message(
            tu, ac[0], ac[1], ac[2], gy[0], gy[1], gy[2], mg[0], mg[1], mg[2], pressure[i], 0.0, alt[i] + _HOME_ALT_AMSL_M,
            25.0, 0x1FFF, 0))
        st = status_at.get(i)
        if st is not None:
            yield ts, pack(mavlink2.MAVLink_estimator_status_message(
                tu, _ESTIMATOR_FLAGS, st[0], st[1], st[2], st[3], st[4], st[5], 0.3, 0.5))
        if i % telem_hz == 0:
            yield ts, pack(mavlink2.MAVLink_extended_sys_state_message(
                mavlink2.MAV_VTOL_STATE_UNDEFINED, mavlink2.MAV_LANDED_STATE_IN_AIR))


def _euler(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=1)


def _mag_body(q: np.ndarray, field_ned: np.ndarray) -> np.ndarray:
    """Earth field (gauss) in body axes for attitudes ``q`` (N, 4)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z); r[:, 0, 1] = 2 * (x * y - w * z); r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z); r[:, 1, 1] = 1 - 2 * (x * x + z * z); r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y); r[:, 2, 1] = 2 * (y * z + w * x); r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return np.einsum("nji,j->ni", r, field_ned)


def write_tlog(path: str | Path, packets: Iterable[tuple[int, bytes]]) -> int:
    """Write a tlog (each packet prefixed by its 8-byte big-endian µs UNIX time); return the packet count."""
    n = 0
    with open(path, "wb") as fh:
        buf = []
        for ts, pkt in packets:
            buf.append(_TLOG_STAMP.pack(ts))
            buf.append(pkt)
            n += 1
            if len(buf) >= 4096:
                fh.write(b"".join(buf))
                buf.clear()
        fh.write(b"".join(buf))
    return n


def stream_udp(
    packets: Iterable[tuple[int, bytes]],
    url: str,
    speed: float = 1.0,
    on_packet: Callable[[int, bytes], None] | None = None,
) -> int:
    """Send packets live to ``url`` (``udpout:HOST:PORT``) at ``speed`` x real time (0 = no pacing).

    Pacing follows the packet timestamps; ``on_packet`` is called for each packet after it is
    sent (e.g. to also write the tlog or advance a progress bar).  Returns the packet count.
    """
    from pymavlink import mavutil

    if not url.startswith("udpout:"):
        raise ValueError(f"expected udpout:HOST:PORT, got {url!r}")
    if not (speed >= 0) or not math.isfinite(speed):
        raise ValueError(f"speed must be a finite number >= 0, got {speed}")
    conn = mavutil.mavlink_connection(url, source_system=SYSTEM_ID, source_component=COMPONENT_ID)
    n = 0
    t0_wall = None
    t0_pkt = None
    try:
        for ts, pkt in packets:
            if speed > 0:
                if t0_wall is None:
                    t0_wall, t0_pkt = time.monotonic(), ts
                due = t0_wall + (ts - t0_pkt) * 1e-6 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            try:
                conn.write(pkt)
            except OSError as exc:  # e.g. nobody listening yet (ICMP port unreachable): keep going
                log.debug("udp send failed: %s", exc)
            n += 1
            if on_packet is not None:
                on_packet(ts, pkt)
    finally:
        conn.close()
    return n
