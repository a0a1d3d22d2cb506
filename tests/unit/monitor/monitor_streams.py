"""Helpers for the live-monitor tests: MAVLink streams encoded from aligned samples."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.samples import SampleArrays

T0_UNIX_S = 1_700_000_000.0


def encode_flight(
    flight: SampleArrays,
    sysid: int = 1,
    compid: int = 1,
    t0_unix_s: float = T0_UNIX_S,
    boot_offset_s: float = 100.0,
    heartbeat_period_s: float = 1.0,
) -> list[tuple[float, bytes]]:
    """PX4-like MAVLink packets for a flight: per cycle ATTITUDE_QUATERNION, ATTITUDE_TARGET,
    LOCAL_POSITION_NED (the cycle clock), plus an autopilot HEARTBEAT every ``heartbeat_period_s``.

    Returns (arrival time on the UNIX clock in whole µs, packet bytes) in arrival order.
    """
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out: list[tuple[float, bytes]] = []
    next_hb = -np.inf
    for i in range(len(flight)):
        t = float(flight.t_s[i])
        t_boot_ms = int(round((t + boot_offset_s) * 1e3))
        t_arr = round((t0_unix_s + t) * 1e6) * 1e-6
        if t >= next_hb:
            hb = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0x80 | 0x01, 0, mavlink2.MAV_STATE_ACTIVE, 3
            )
            out.append((t_arr, hb.pack(enc)))
            next_hb = t + heartbeat_period_s
        q = flight.q_nb[i]
        w = flight.omega_frd_rad_s[i]
        sp = flight.rate_sp_frd_rad_s[i]
        p = flight.pos_ned_m[i]
        v = flight.vel_ned_m_s[i]
        aq = mavlink2.MAVLink_attitude_quaternion_message(t_boot_ms, *map(float, q), *map(float, w))
        at = mavlink2.MAVLink_attitude_target_message(
            t_boot_ms, 0b10000000, [float(x) for x in q], *map(float, np.nan_to_num(sp)), float(flight.thrust[i])
        )
        lp = mavlink2.MAVLink_local_position_ned_message(t_boot_ms, *map(float, p), *map(float, v))
        out.append((t_arr, aq.pack(enc)))
        out.append((t_arr, at.pack(enc)))
        out.append((t_arr, lp.pack(enc)))
    return out


def decode(packets: list[tuple[float, bytes]]):
    """(msg, t_arrival_s) pairs from encoded packets (one parser, as a link does)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for t, b in packets:
        for m in parser.parse_buffer(b) or []:
            out.append((m, t))
    return out




def batch_reference(msgs, profile, sysid=None):
    """What ``skydrift analyze`` computes on the same messages: align everything, keep the airborne
    samples with the log rule (``telemetry.logs.airborne_mask``), run the batch detector.

    Returns (warnings, scored samples).
    """
    from skydrift.alignment import MavlinkAligner, rows_to_arrays
    from skydrift.detector import StabilityDriftDetector
    from skydrift.alignment.airborne import airborne_mask

    al = MavlinkAligner(sysid=sysid, t0_s=msgs[0][1])
    for m, t in msgs:
        al.update(m, t)
    cols = rows_to_arrays(al.rows)
    landed, armed = cols.pop("landed_state"), cols.pop("armed")
    arr = SampleArrays(**cols)
    in_air = np.where(landed >= 0, (landed == 2).astype(np.int64), -1)
    mask, _ = airborne_mask(arr.t_s, arr.thrust, in_air, armed)
    air = arr.select(mask)
    return StabilityDriftDetector(profile).run(air).warnings, air


def split_live_warnings(live_t_s, ref_t_s, end_t_s, settle_s):
    """Live warning times matched to the batch ones; the rest must lie in the last ``settle_s``
    before ``end_t_s`` (what a log reader trims and a live monitor cannot know yet)."""
    ref = list(ref_t_s)
    matched = [t for t in live_t_s if any(abs(t - r) < 1e-9 for r in ref)]
    extra = [t for t in live_t_s if not any(abs(t - r) < 1e-9 for r in ref)]
    return matched, extra
