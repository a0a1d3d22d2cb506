"""Synthetic PX4-like MAVLink telemetry for the telemetry tests (seeded, no files needed).

``px4_stream`` yields (arrival_s, packed MAVLink bytes) in the order PX4 sends them:
ATTITUDE_QUATERNION + ATTITUDE, then ATTITUDE_TARGET + LOCAL_POSITION_NED 8 ms later,
SERVO_OUTPUT_RAW 16 ms later, each cycle 20 ms; ESTIMATOR_STATUS at 10 Hz; HEARTBEAT and
EXTENDED_SYS_STATE at 1 Hz (on the ground for ``ground_s`` at both ends, else in the air).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

T0_UNIX_S = 1_700_000_000.0
PERIOD_S = 0.020


def encoder(sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def truth(k: int) -> dict:
    """The synthetic vehicle state at cycle k (slow circle at 10 m, small yaw motion)."""
    t = k * PERIOD_S
    w = 0.2
    pos = (2.0 * math.cos(w * t), 2.0 * math.sin(w * t), -10.0)
    vel = (-0.4 * math.sin(w * t), 0.4 * math.cos(w * t), 0.0)
    yaw = 0.1 * math.sin(0.5 * t)
    yaw_rate = 0.05 * math.cos(0.5 * t)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return {"pos": pos, "vel": vel, "q": q, "rates": (0.0, 0.0, yaw_rate), "yaw": yaw, "thrust": 0.5 + 0.01 * math.sin(t)}


def px4_stream(n_cycles: int = 1500, *, ground_s: float = 2.0, sysid: int = 1, boot_ms0: int = 5000,
               seed: int | np.random.Generator = 0, noise: float = 0.0, vel_bias_from_s: float | None = None,
               autopilot: int = 12):
    """Yield (arrival_s, bytes, kind) for a synthetic PX4 flight of ``n_cycles`` 20 ms cycles.

    ``autopilot``: the MAV_AUTOPILOT its HEARTBEAT names (12 PX4; 3 ArduPilot for a stream that
    only claims to be another autopilot's).

    ``noise`` scales seeded measurement noise (1 = 2 mm, 5 mm/s, 1 mrad, 5 mrad/s);
    ``vel_bias_from_s``: from then on the reported velocity drifts away (0.5 m/s per s)
    from what the position does, a stand-in for a degrading estimate.
    """
    rng = np.random.default_rng(seed)
    mav = encoder(sysid)
    gcs = encoder(255, 190)
    dur = n_cycles * PERIOD_S
    for k in range(n_cycles):
        tb_ms = boot_ms0 + 20 * k
        s = truth(k)
        if noise:
            s["pos"] = tuple(np.add(s["pos"], rng.normal(0, 0.002 * noise, 3)))
            s["vel"] = tuple(np.add(s["vel"], rng.normal(0, 0.005 * noise, 3)))
            s["rates"] = tuple(np.add(s["rates"], rng.normal(0, 0.005 * noise, 3)))
            e = rng.normal(0, 0.0005 * noise, 3)
            q = np.array([1.0, *e])
            w0, x0, y0, z0 = s["q"]
            w1, x1, y1, z1 = q / np.linalg.norm(q)
            s["q"] = (w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                      w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1)
        if vel_bias_from_s is not None and k * PERIOD_S > vel_bias_from_s:
            b = 0.5 * (k * PERIOD_S - vel_bias_from_s)
            s["vel"] = (s["vel"][0] + b, s["vel"][1], s["vel"][2])
        arr = T0_UNIX_S + tb_ms * 1e-3 + 0.0003 * rng.random()
        t = k * PERIOD_S
        if k % 50 == 0:
            armed = 128 if 0.5 < t < dur - 0.5 else 0
            yield arr, mavlink.MAVLink_heartbeat_message(2, autopilot, 1 | armed, 0, 4, 3).pack(mav), "HEARTBEAT"
            yield arr, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs), "HEARTBEAT"
            landed = 1 if (t < ground_s or t > dur - ground_s) else 2
            yield arr, mavlink.MAVLink_extended_sys_state_message(0, landed).pack(mav), "EXTENDED_SYS_STATE"
        q = s["q"]
        p, qq, r = s["rates"]
        yield arr, mavlink.MAVLink_attitude_quaternion_message(tb_ms, *q, p, qq, r, [0, 0, 0, 0]).pack(mav), "ATTITUDE_QUATERNION"
        yield arr, mavlink.MAVLink_attitude_message(tb_ms, 0.0, 0.0, s["yaw"], p, qq, r).pack(mav), "ATTITUDE"
        yield arr + 0.008, mavlink.MAVLink_attitude_target_message(tb_ms + 8, 0, list(q), 0.0, 0.0, 0.01, s["thrust"]).pack(mav), "ATTITUDE_TARGET"
        yield arr + 0.008, mavlink.MAVLink_local_position_ned_message(tb_ms + 8, *s["pos"], *s["vel"]).pack(mav), "LOCAL_POSITION_NED"
        pwm = int(1000 + 1000 * s["thrust"])
        yield arr + 0.016, mavlink.MAVLink_servo_output_raw_message((tb_ms + 16) * 1000 % 2**32, 0, pwm, pwm, pwm, pwm, 900, 900, 900, 900).pack(mav), "SERVO_OUTPUT_RAW"
        if k % 5 == 0:
            yield arr + 0.017, mavlink.MAVLink_estimator_status_message((tb_ms + 17) * 1000, 0, 0.1, 0.2, 0.3, 0.05, 0.0, 0.0, 0.5, 0.5).pack(mav), "ESTIMATOR_STATUS"


def tlog_bytes(stream) -> bytes:
    """Pack (arrival_s, bytes, ...) items into tlog format (8-byte big-endian µs + packet)."""
    out = bytearray()
    for item in stream:
        arr, buf = item[0], item[1]
        out += struct.pack(">Q", int(round(arr * 1e6))) + buf
    return bytes(out)


def write_tlog(path: Path, stream) -> Path:
    path.write_bytes(tlog_bytes(stream))
    return path


def parse(buf: bytes) -> list:
    """Decode packed bytes back into pymavlink messages (with their source ids)."""
    m = mavlink.MAVLink(None)
    m.robust_parsing = True
    return m.parse_buffer(buf) or []


def messages(stream) -> list[tuple[float, object]]:
    """(arrival_s, message) pairs of a stream, decoded as a receiver would."""
    out = []
    for item in stream:
        for msg in parse(item[1]):
            out.append((item[0], msg))
    return out
