"""MAVLink 2 output of the simulator, as PX4 streams it to a ground station.

Encodes the per-cycle values of a simulated flight (``MavlinkFrames``, built by
``skydrift.sim.flight``; this module knows nothing of the flight itself) with pymavlink's
common dialect (system 1, component 1): per 50 Hz cycle ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, ATTITUDE_TARGET, SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS, SCALED_IMU
(calibrated IMU without the estimator's bias correction, mG and mrad/s: an IMU attack shows
in full), HIGHRES_IMU (the same minus the estimator's bias estimate, SI units);
ESTIMATOR_STATUS (flags, innovation test ratios) and ODOMETRY (its ``reset_counter``) at
10 Hz; HEARTBEAT and EXTENDED_SYS_STATE at 1 Hz.  All packets of a cycle carry the same timestamp,
``epoch + time since boot`` (µs), so the tlog clock and ``time_boot_ms`` agree exactly and
the same seed gives the same bytes.

* ``iter_packets(flight)`` -> (unix_time_us, packet bytes) in send order;
* ``write_tlog(path, packets)``: standard tlog (8-byte big-endian µs timestamp + packet);
* ``stream_udp(packets, url, speed)``: live over ``udpout:HOST:PORT`` at ``speed`` x real time.

Motor outputs go out as PX4 does it: PWM-like values ``1000 + 1000 u`` (us) in
ACTUATOR_OUTPUT_STATUS.actuator (float) and SERVO_OUTPUT_RAW (integer), unused channels 900.
"""

from __future__ import annotations

import inspect
import logging
import math
import operator
import struct
import time
from pathlib import Path
from typing import Callable, Iterable, Iterator

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from .sensors import pressure_from_altitude_hpa

log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = 1
AUTOPILOT = mavlink2.MAV_AUTOPILOT_PX4
"""The autopilot the simulated vehicle's HEARTBEAT names (its estimator and streams are PX4's)."""
# PX4 offboard, armed: base mode custom|stabilize|guided|auto|armed; PX4 main mode 6 = OFFBOARD
_BASE_MODE = 157
_CUSTOM_MODE = 6 << 16
SCALED_IMU_ACCEL_M_S2 = 9.80665e-3
"""One SCALED_IMU accelerometer count (mG) in m/s^2."""
SCALED_IMU_GYRO_RAD_S = 1e-3
"""One SCALED_IMU gyroscope count (mrad/s) in rad/s."""
_TLOG_STAMP = struct.Struct(">Q")
_HOME_ALT_AMSL_M = 488.0  # altitude of the take-off point above mean sea level (PX4 SITL's default home)


class _Sink:
    """pymavlink needs a file-like object; packets are taken from ``pack`` instead."""

    def write(self, data: bytes) -> None:  # pragma: no cover - never called
        pass


def _encoder() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(_Sink(), srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
    return mav


def scaled_imu_counts(accel_frd_m_s2: NDArray[np.float64], gyro_frd_rad_s: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """SCALED_IMU integer fields (mG, mrad/s; rounded, saturated to int16) of IMU readings (N, 3)."""
    acc = np.clip(np.rint(np.asarray(accel_frd_m_s2, dtype=float) / SCALED_IMU_ACCEL_M_S2), -32768, 32767)
    gyr = np.clip(np.rint(np.asarray(gyro_frd_rad_s, dtype=float) / SCALED_IMU_GYRO_RAD_S), -32768, 32767)
    return acc.astype(np.int64), gyr.astype(np.int64)


@dataclass(frozen=True)
class MavlinkFrames:
    """The values of each 50 Hz cycle that the writer sends, as the autopilot holds them.

    Attributes
    ----------
    epoch_unix_us : int
        UNIX time of boot (µs); packet timestamps are ``epoch + boot_us``.
    telemetry_rate_hz : int
        Cycle rate (HEARTBEAT / EXTENDED_SYS_STATE go out every ``telemetry_rate_hz`` cycles).
    boot_us, boot_ms : (N,) int
        Vehicle clock of each cycle (µs, ms).
    pos_ned_m, vel_ned_m_s, q_nb, omega_frd_rad_s : (N, 3|4)
        Estimated state (omega: the filtered, bias-corrected rate).
    thrust, rate_sp_frd_rad_s, q_sp : (N,), (N, 3), (N, 4)
        Collective thrust, rate and attitude setpoints.
    actuator_us : (N, 4)
        Motor outputs, PWM-like (µs).
    scaled_accel_mg, scaled_gyro_mrad_s : (N, 3) int
        SCALED_IMU fields (raw calibrated IMU, attack included).
    highres_accel_frd_m_s2, highres_gyro_frd_rad_s : (N, 3)
        HIGHRES_IMU: IMU minus the estimator's bias estimate.
    baro_alt_m : (N,)
        Barometric altitude above the start (m).
    true_q_nb : (N, 4)
        True attitude (for the magnetometer fields).
    status_index : (M,) int
        Cycle index of each ESTIMATOR_STATUS / ODOMETRY.
    test_ratios : (M, 6)
        Innovation test ratios (vel, pos_horiz, pos_vert, mag, hagl, tas).
    status_flags, reset_count : (M,) int
        ESTIMATOR_STATUS.flags and the estimator's reset count (ODOMETRY.reset_counter).
    mag_field_ned_gauss : (3,)
        Earth magnetic field (gauss, NED).
    """

    epoch_unix_us: int
    telemetry_rate_hz: int
    boot_us: NDArray[np.int64]
    boot_ms: NDArray[np.int64]
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    omega_frd_rad_s: NDArray[np.float64]
    thrust: NDArray[np.float64]
    rate_sp_frd_rad_s: NDArray[np.float64]
    q_sp: NDArray[np.float64]
    actuator_us: NDArray[np.float64]
    scaled_accel_mg: NDArray[np.int64]
    scaled_gyro_mrad_s: NDArray[np.int64]
    highres_accel_frd_m_s2: NDArray[np.float64]
    highres_gyro_frd_rad_s: NDArray[np.float64]
    baro_alt_m: NDArray[np.float64]
    true_q_nb: NDArray[np.float64]
    status_index: NDArray[np.int64]
    test_ratios: NDArray[np.float64]
    status_flags: NDArray[np.int64]
    reset_count: NDArray[np.int64]
    mag_field_ned_gauss: NDArray[np.float64]


class _Packer:
    """MAVLink 2 framing of one message type without building pymavlink message objects.

    pymavlink's ``msg.pack(mav)`` builds a header object, a bytearray and a CRC object per
    packet, which made encoding a flight cost about as much as simulating it.  This does the
    same framing with the message class's own precompiled payload ``struct.Struct``, wire field
    order, array lengths, CRC extra and pymavlink's ``x25crc``; so nothing of the protocol is
    re-derived here.  ``tests/unit/sim/test_sim_mavlink.py`` checks byte identity with
    ``msg.pack`` on whole flights.
    """

    __slots__ = ("cls", "defaults", "getter", "arrays", "struct", "crc_extra", "msgid_lo", "msgid_hi")

    def __init__(self, cls) -> None:
        self.cls = cls
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        if [p.name for p in params] != list(cls.fieldnames):
            raise TypeError(f"{cls.__name__}: constructor arguments differ from its field names")
        self.defaults = tuple(p.default for p in params)
        # constructor arguments in wire order; array fields are spliced in afterwards (last first,
        # so that the earlier positions stay valid)
        self.getter = operator.itemgetter(*(cls.fieldnames.index(n) for n in cls.ordered_fieldnames))
        self.arrays = tuple(reversed([i for i, k in enumerate(cls.array_lengths) if k]))
        self.struct = cls.unpacker
        self.crc_extra = bytes((cls.crc_extra,))
        self.msgid_lo, self.msgid_hi = cls.id & 0xFFFF, cls.id >> 16

    def pack(self, seq: int, args: tuple) -> bytes:
        """The packet of the message ``cls(*args)`` with sequence number ``seq`` (sysid/compid of this module)."""
        if len(args) < len(self.defaults):
            args = tuple(args) + self.defaults[len(args):]
        values = self.getter(args)
        if self.arrays:
            values = list(values)
            for i in self.arrays:
                values[i:i + 1] = values[i]
        payload = self.struct.pack(*values)
        # MAVLink 2 truncates trailing zero bytes of the payload (keeping at least one)
        payload = payload.rstrip(b"\0") or payload[:1]
        body = _V2_HEADER.pack(253, len(payload), 0, 0, seq, SYSTEM_ID, COMPONENT_ID, self.msgid_lo, self.msgid_hi) + payload
        return body + _CRC.pack(_crc16(body[1:] + self.crc_extra))


def _crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data`` by pymavlink (its C implementation when fastcrc is installed)."""
    return mavlink2.x25crc(data).crc


if getattr(mavlink2, "mcrf4xx", None) is not None:  # the function pymavlink's x25crc calls, without the object
    def _crc16(data: bytes) -> int:  # noqa: F811
        """MAVLink's CRC-16/MCRF4XX of ``data`` (fastcrc, as pymavlink uses it)."""
        return mavlink2.mcrf4xx(data, 0xFFFF)


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_PACKERS: dict[type, _Packer] = {}


def _packer(cls) -> _Packer:
    p = _PACKERS.get(cls)
    if p is None:
        p = _PACKERS[cls] = _Packer(cls)
    return p


def iter_packets(frames: MavlinkFrames) -> Iterator[tuple[int, bytes]]:
    """MAVLink 2 packets of the cycles ``frames`` in send order as (unix_time_us, bytes)."""
    packers: dict[type, Callable[[int, tuple], bytes]] = {}
    seq = 0
    for ts, cls, args in iter_messages(frames):
        pk = packers.get(cls)
        if pk is None:
            pk = packers[cls] = _packer(cls).pack
        yield ts, pk(seq, args)
        seq = (seq + 1) & 0xFF


def iter_packets_pymavlink(frames: MavlinkFrames) -> Iterator[tuple[int, bytes]]:
    """The packets of ``iter_packets`` built with pymavlink's message objects (slow; the reference)."""
    mav = _encoder()
    seq = 0
    for ts, cls, args in iter_messages(frames):
        mav.seq = seq
        seq = (seq + 1) % 256
        yield ts, cls(*args).pack(mav)


def iter_messages(frames: MavlinkFrames) -> Iterator[tuple[int, type, tuple]]:
    """The messages of the cycles ``frames`` in send order as (unix_time_us, pymavlink class, constructor args)."""
    m = frames
    epoch_us = int(m.epoch_unix_us)
    boot_us = m.boot_us.tolist()
    boot_ms = m.boot_ms.tolist()
    pos, vel, q, w = m.pos_ned_m.tolist(), m.vel_ned_m_s.tolist(), m.q_nb.tolist(), m.omega_frd_rad_s.tolist()
    eul = _euler(m.q_nb).tolist()
    thrust, rate_sp, q_sp, act = m.thrust.tolist(), m.rate_sp_frd_rad_s.tolist(), m.q_sp.tolist(), m.actuator_us.tolist()
    imu_acc, imu_gyr = m.highres_accel_frd_m_s2.tolist(), m.highres_gyro_frd_rad_s.tolist()
    s_acc, s_gyr = m.scaled_accel_mg.tolist(), m.scaled_gyro_mrad_s.tolist()
    mag = _mag_body(m.true_q_nb, m.mag_field_ned_gauss).tolist()
    mag_mg = np.rint(_mag_body(m.true_q_nb, m.mag_field_ned_gauss) * 1000.0).astype(np.int64).tolist()
    alt = m.baro_alt_m.tolist()
    alt_amsl = m.baro_alt_m + _HOME_ALT_AMSL_M
    pressure = pressure_from_altitude_hpa(alt_amsl).tolist()
    status_at = {int(i): (r, int(f), int(c)) for i, r, f, c in zip(
        m.status_index.tolist(), m.test_ratios.tolist(), m.status_flags.tolist(), m.reset_count.tolist())}
    telem_hz = int(m.telemetry_rate_hz)
    nan_cov = [float("nan")] * 21
    heartbeat = (mavlink2.MAV_TYPE_QUADROTOR, AUTOPILOT, _BASE_MODE, _CUSTOM_MODE, mavlink2.MAV_STATE_ACTIVE, 3)
    ext_state = (mavlink2.MAV_VTOL_STATE_UNDEFINED, mavlink2.MAV_LANDED_STATE_IN_AIR)
    repr_offset = [0.0] * 4
    unused = (900,) * 12
    act_pad = [900.0] * 12 + [0.0] * 16
    HB, ATT, ATTQ = mavlink2.MAVLink_heartbeat_message, mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_attitude_quaternion_message
    SIMU, HIMU, LPOS = mavlink2.MAVLink_scaled_imu_message, mavlink2.MAVLink_highres_imu_message, mavlink2.MAVLink_local_position_ned_message
    ATGT, SERVO, AOUT = mavlink2.MAVLink_attitude_target_message, mavlink2.MAVLink_servo_output_raw_message, mavlink2.MAVLink_actuator_output_status_message
    ESTS, ODOM, EXTS = mavlink2.MAVLink_estimator_status_message, mavlink2.MAVLink_odometry_message, mavlink2.MAVLink_extended_sys_state_message
    frame_local, frame_body, est_type = mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE
    for i in range(len(boot_us)):
        ts = epoch_us + boot_us[i]
        tb = boot_ms[i]
        tu = boot_us[i]
        if i % telem_hz == 0:
            yield ts, HB, heartbeat
        r, p_, y = eul[i]
        wx, wy, wz = w[i]
        yield ts, ATT, (tb, r, p_, y, wx, wy, wz)
        qi = q[i]
        yield ts, ATTQ, (tb, qi[0], qi[1], qi[2], qi[3], wx, wy, wz, repr_offset)
        # The cycle's IMU readings go out before its position, so that a receiver pairing each
        # state with the latest IMU reading at or before it pairs those of the same cycle.
        sa, sg, mm = s_acc[i], s_gyr[i], mag_mg[i]
        yield ts, SIMU, (tb, sa[0], sa[1], sa[2], sg[0], sg[1], sg[2], mm[0], mm[1], mm[2], 2500)
        ac, gy, mg = imu_acc[i], imu_gyr[i], mag[i]
        yield ts, HIMU, (tu, ac[0], ac[1], ac[2], gy[0], gy[1], gy[2], mg[0], mg[1], mg[2], pressure[i], 0.0,
                         alt[i] + _HOME_ALT_AMSL_M, 25.0, 0x1FFF, 0)
        pi, vi = pos[i], vel[i]
        yield ts, LPOS, (tb, pi[0], pi[1], pi[2], vi[0], vi[1], vi[2])
        rs = rate_sp[i]
        yield ts, ATGT, (tb, 0, q_sp[i], rs[0], rs[1], rs[2], thrust[i])
        a = act[i]
        yield ts, SERVO, (tu & 0xFFFFFFFF, 0, int(round(a[0])), int(round(a[1])), int(round(a[2])), int(round(a[3])), *unused)
        yield ts, AOUT, (tu, 16, a + act_pad)
        st = status_at.get(i)
        if st is not None:
            rt, flags, resets = st
            yield ts, ESTS, (tu, flags, rt[0], rt[1], rt[2], rt[3], rt[4], rt[5], 0.3, 0.5)
            yield ts, ODOM, (tu, frame_local, frame_body, pi[0], pi[1], pi[2], qi, vi[0], vi[1], vi[2],
                             wx, wy, wz, nan_cov, nan_cov, resets & 0xFF, est_type, 100)
        if i % telem_hz == 0:
            yield ts, EXTS, ext_state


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
    stamp = _TLOG_STAMP.pack
    with open(path, "wb") as fh:
        buf: list[bytes] = []
        append = buf.append
        for ts, pkt in packets:
            append(stamp(ts) + pkt)
            n += 1
            if not n & 2047:  # written in chunks: a long flight never sits in memory twice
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
