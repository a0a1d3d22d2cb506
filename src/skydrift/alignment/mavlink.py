"""Alignment: raw MAVLink messages -> aligned control cycles (x_t, u_t) on the vehicle clock.

PX4 streams the state and the control as separate messages that arrive a few
milliseconds apart (ATTITUDE_QUATERNION, then ATTITUDE_TARGET and
LOCAL_POSITION_NED, then SERVO_OUTPUT_RAW, each ~50 Hz).  ``MavlinkAligner``
is fed these messages one by one, live or from a replayed .tlog, and emits one
``Sample`` per state cycle.  The cycle clock is LOCAL_POSITION_NED (the full
state is only new when position and velocity are new); each sample takes the
latest attitude (ATTITUDE_QUATERNION, fallback ATTITUDE; its own stamp is kept
in ``att_t_boot_s``) and, from each control stream (ATTITUDE_TARGET thrust and
body-rate setpoint; motors from ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW),
the message nearest in vehicle time to the position: a cycle waits for the
first control message stamped at or after the position (PX4 sends
ATTITUDE_TARGET just before LOCAL_POSITION_NED with the same stamp and the
motor outputs 8 ms later), at most until the next position arrives.  Thrust
falls back to the mean motor output, then to VFR_HUD throttle (ArduPilot).
Everything paired must lie within a few nominal intervals of the position.  Time stamps are never smoothed:
``dt_s`` is measured on the vehicle clock (``time_boot_ms``), because jitter is
an attack signal.

Bad telemetry is dropped and counted in ``AlignmentStats``, never fatal:
duplicates (same type, same vehicle time), out-of-order messages (vehicle time
going back a little), non-finite values, data from other systems, CRC
failures (pymavlink ``BAD_DATA``).  A gap in the state stream (more than
``gap_factor`` nominal intervals) or a clock reset (vehicle time going back by
more than ``reset_s``: a reboot, once the stream's next packet goes on from the new
clock; a lone packet on another clock is dropped and counted as a clock outlier)
starts a new segment; segments are never bridged.  The streaming path does no per-message numpy work, so replaying a log
costs little more than parsing it.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frames import quat_from_euler_scalar
from ..samples import Sample
from .plausible import plausible_state
from .streams import (ATTITUDE_TYPES, CONTROL_TYPES, EXTRA_TYPES, IMU_TYPES, MESSAGE_TYPES, POSITION_TYPES,
                      REQUIRED_STREAMS)

log = logging.getLogger(__name__)

MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
SERVO_CLOCK_PERIOD_S = 2**32 * 1e-6
"""SERVO_OUTPUT_RAW.time_usec is a uint32 count of µs: it wraps after this many seconds."""

__all__ = ["MavlinkAligner", "AlignmentStats", "rows_to_arrays", "ROW_FIELDS", "MESSAGE_TYPES", "REQUIRED_STREAMS",
           "POSITION_TYPES", "ATTITUDE_TYPES", "CONTROL_TYPES", "IMU_TYPES", "EXTRA_TYPES", "ESTIMATOR_RATIO_FIELDS"]

ESTIMATOR_RATIO_FIELDS = ("vel_ratio", "pos_horiz_ratio", "pos_vert_ratio", "mag_ratio", "hagl_ratio", "tas_ratio")
"""Columns of the ESTIMATOR_STATUS innovation test ratios (same order for ULog estimator_status)."""

# Row layout produced by the aligner (one tuple per sample), see ``rows_to_arrays``.
ROW_FIELDS = (
    "t_s", "t_boot_s", "dt_s",
    "px", "py", "pz", "vx", "vy", "vz",
    "qw", "qx", "qy", "qz",
    "p", "q", "r",
    "thrust",
    "m1", "m2", "m3", "m4",
    "rsp_x", "rsp_y", "rsp_z",
    "segment", "landed_state", "armed",
    "att_t_boot_s",
    "ax", "ay", "az", "gx", "gy", "gz", "imu_t_boot_s", "est_flags",
)
_NAN = float("nan")
_NO_IMU = (_NAN,) * 7


@dataclass
class AlignmentStats:
    """Counters of what the aligner used, dropped and why.

    Attributes
    ----------
    messages : int
        Messages fed (all types).
    per_type : dict[str, int]
        Messages fed per MAVLink type.
    samples : int
        Aligned samples emitted.
    segments : int
        Gap-free segments started.
    duplicates, out_of_order, non_finite : int
        Messages dropped: same vehicle time as the previous one of its type,
        vehicle time going back (less than a reset), NaN/inf in a used field.
    invalid : int
        Messages dropped for impossible values (e.g. a zero quaternion).
    gaps : int
        State intervals longer than ``gap_factor`` nominal intervals (a new segment each).
    clock_resets : int
        Vehicle clock going back by more than ``reset_s`` (reboot; a new segment each).  A
        state stream's first packet on the new clock is held back until its next packet
        confirms the reboot (goes on from it); that first packet is not scored.
    clock_outliers : int
        State packets whose vehicle time went back by more than ``reset_s`` while the stream's
        next packet went on on the old clock: a lone packet on another clock (damage, or
        injected: a spoofed ``time_boot_ms`` = 0 would otherwise restart the windows each time).
        Dropped; no new segment.
    implausible : int
        Samples dropped for values no multicopter has (``alignment.plausible``; the next
        sample starts a new segment), as a log reader drops them.
    stale_state : int
        Position messages without an attitude close enough in vehicle time (no sample).
    stale_control : int
        Position messages without a recent control input (no sample).
    other_source : int
        Messages from another system / component than the locked vehicle, and attitude messages
        before the vehicle's autopilot component is known (a gimbal or a companion computer of
        the same system sends ATTITUDE too: the component is taken from the autopilot's
        HEARTBEAT or its first state message, never from an attitude).
    bad_data : int
        Packets pymavlink could not decode (bad CRC, garbage); it resynchronises on the next packet.
    """

    messages: int = 0
    per_type: dict[str, int] = field(default_factory=dict)
    samples: int = 0
    segments: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    non_finite: int = 0
    invalid: int = 0
    implausible: int = 0
    gaps: int = 0
    clock_resets: int = 0
    clock_outliers: int = 0
    stale_state: int = 0
    stale_control: int = 0
    other_source: int = 0
    bad_data: int = 0

    def to_dict(self) -> dict[str, Any]:
        """All counters as a plain dict (JSON-ready)."""
        d = {k: v for k, v in self.__dict__.items() if k != "per_type"}
        d["per_type"] = dict(sorted(self.per_type.items()))
        return d

    @property
    def dropped(self) -> int:
        """Messages or cycles dropped for any reason."""
        return (self.duplicates + self.out_of_order + self.non_finite + self.invalid
                + self.stale_state + self.stale_control + self.bad_data + self.clock_outliers)


def _finite(*values: float) -> bool:
    s = 0.0
    for v in values:
        s += v
    return s - s == 0.0  # NaN or +-inf anywhere makes this NaN


def _pwm_to_unit(pwm: float) -> float:
    """PWM (us, 1000..2000) -> 0..1; 0 or 65535 (output disabled) -> NaN."""
    if pwm <= 0.0 or pwm >= 65535.0:
        return _NAN
    u = (pwm - 1000.0) * 0.001
    return 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)


class MavlinkAligner:
    """Streaming aligner of MAVLink telemetry into ``Sample`` cycles.

    Parameters
    ----------
    sysid : int or None
        MAVLink system id of the vehicle.  None: the first autopilot seen
        (HEARTBEAT with autopilot != MAV_AUTOPILOT_INVALID), or, before any
        heartbeat, the first system that sends a state message.
    gap_factor : float
        A state interval longer than ``gap_factor`` times the nominal interval
        (running median of the last intervals) starts a new segment.
    reset_s : float
        Vehicle time going back by more than this (s) is a clock reset (reboot);
        less is an out-of-order message, dropped.
    max_age_intervals : float
        Attitude and control must be within this many nominal intervals of the
        position's vehicle time to be paired with it.
    t0_s : float or None
        Origin of ``Sample.t_s`` (s, arrival clock).  None: the arrival time of
        the first message fed.
    collect_imu : bool
        Also keep every HIGHRES_IMU / SCALED_IMU reading in ``imu`` (off by default; the
        samples carry the IMU reading paired with their cycle either way).
    make_samples : bool
        ``update`` returns ``Sample`` objects (default).  False: rows are only
        appended to ``rows`` (the log readers' fast path) and ``update`` returns [].
    compid : int or None
        The autopilot's component id when known beforehand (a live monitor knows it from the
        heartbeat that made the vehicle); None: taken from the first autopilot HEARTBEAT or
        state message.
    """

    def __init__(
        self,
        sysid: int | None = None,
        *,
        gap_factor: float = 3.0,
        reset_s: float = 1.0,
        max_age_intervals: float = 3.0,
        t0_s: float | None = None,
        collect_imu: bool = False,
        make_samples: bool = True,
        compid: int | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.gap_factor = float(gap_factor)
        self.reset_s = float(reset_s)
        self.max_age_intervals = float(max_age_intervals)
        self.t0_s = t0_s
        self.collect_imu = collect_imu
        self.make_samples = make_samples
        self._handlers = {
            "LOCAL_POSITION_NED": self._on_position,
            "ATTITUDE_QUATERNION": self._on_attitude_quaternion,
            "ATTITUDE": self._on_attitude,
            "ATTITUDE_TARGET": self._on_attitude_target,
            "SERVO_OUTPUT_RAW": self._on_servo,
            "ACTUATOR_OUTPUT_STATUS": self._on_actuator_status,
            "VFR_HUD": self._on_vfr_hud,
            "HEARTBEAT": self._on_heartbeat,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "ESTIMATOR_STATUS": self._on_estimator_status,
            "HIGHRES_IMU": self._on_highres_imu,
            "SCALED_IMU": self._on_scaled_imu,
        }
        self.reset()

    # -- public API -------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (counters, caches, time origin)."""
        self.stats = AlignmentStats()
        self.rows: list[tuple] = []
        self._t0 = self.t0_s
        self._locked_sysid = self.sysid
        self._locked_compid: int | None = self.compid if self.sysid is not None else None
        self._seen: set[str] = set()
        self._est_t: list[float] = []
        self._est_ratios: list[tuple[float, ...]] = []
        self.imu: dict[str, list] = {"t_s": [], "t_boot_s": [], "gyro_frd_rad_s": [], "accel_frd_m_s2": [], "source": []}
        self._landed_state: int | None = None
        self._armed: bool | None = None
        self._mav_type: int | None = None
        self._autopilot: int | None = None
        self._est_flags = -1
        self._scaled_imu_tb = -math.inf
        self._segment = -1
        self._dts: deque[float] = deque(maxlen=15)
        self._nominal_dt = _NAN
        self._reset_vehicle_clock(count=False)

    def update(self, msg: Any, t_arrival_s: float) -> list[Sample]:
        """Feed one pymavlink message received at ``t_arrival_s`` (s, any epoch).

        Returns the samples completed by this message (usually 0 or 1).
        """
        st = self.stats
        st.messages += 1
        try:
            mtype = msg._type  # what pymavlink's get_type() returns, without the call
        except AttributeError:
            mtype = msg.get_type()
        per = st.per_type
        per[mtype] = per.get(mtype, 0) + 1
        if self._t0 is None:
            self._t0 = t_arrival_s
        if mtype == "BAD_DATA":
            st.bad_data += 1
            return []
        handler = self._handlers.get(mtype)
        if handler is None:
            return []
        compid = self._locked_compid
        if compid is not None and self._locked_sysid is not None:
            # locked on one component: what _accept_source decides then, read from the header
            try:
                h = msg._header
                ok = h.srcSystem == self._locked_sysid and h.srcComponent == compid
            except AttributeError:
                ok = self._accept_source(msg, mtype)
        else:
            ok = self._accept_source(msg, mtype)
        if not ok:
            st.other_source += 1
            return []
        n_before = len(self.rows)
        handler(msg, t_arrival_s - self._t0)
        if len(self.rows) == n_before or not self.make_samples:
            return []
        return [self._row_to_sample(r) for r in self.rows[n_before:]]

    def flush(self) -> list[Sample]:
        """Emit the cycle still waiting for its control messages (end of a log or stream).

        A packet on another clock that nothing confirmed by now is counted as a clock outlier.
        """
        self.stats.clock_outliers += len(self._clock_jump)
        self._clock_jump.clear()
        if self._pending is None:
            return []
        n_before = len(self.rows)
        self._finalize()
        if not self.make_samples:
            return []
        return [self._row_to_sample(r) for r in self.rows[n_before:]]

    def missing_streams(self) -> list[str]:
        """Required streams not seen yet, e.g. ``["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION|ATTITUDE"]``."""
        return ["|".join(types) for types in REQUIRED_STREAMS.values() if not any(t in self._seen for t in types)]

    @property
    def estimator_ratios(self) -> tuple[list[float], list[tuple[float, ...]]]:
        """ESTIMATOR_STATUS innovation test ratios: (t_s list, ratio tuples in ``ESTIMATOR_RATIO_FIELDS`` order)."""
        return self._est_t, self._est_ratios

    @property
    def landed_state(self) -> int | None:
        """Last EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE), None if never received."""
        return self._landed_state

    @property
    def armed(self) -> bool | None:
        """Armed flag of the last autopilot HEARTBEAT, None if never received."""
        return self._armed

    @property
    def mav_type(self) -> int | None:
        """MAV_TYPE of the followed vehicle's HEARTBEAT, None if never received."""
        return self._mav_type

    @property
    def autopilot(self) -> int | None:
        """MAV_AUTOPILOT of the followed vehicle's HEARTBEAT, None if never received."""
        return self._autopilot

    @property
    def nominal_dt_s(self) -> float:
        """Median of the recent state intervals (s, vehicle clock); NaN until three are known."""
        return self._nominal_dt

    @property
    def locked_sysid(self) -> int | None:
        """The system id being followed (None until one is chosen)."""
        return self._locked_sysid

    # -- internals ----------------------------------------------------------------------
    def _accept_source(self, msg: Any, mtype: str) -> bool:
        sysid = msg.get_srcSystem()
        if self._locked_sysid is None:
            if mtype == "HEARTBEAT":
                if msg.autopilot == MAV_AUTOPILOT_INVALID:
                    return False
                self._locked_sysid = sysid
                self._locked_compid = msg.get_srcComponent()
                log.info("following system %d component %d", sysid, self._locked_compid)
                return True
            if mtype in POSITION_TYPES:
                self._locked_sysid = sysid
                self._locked_compid = msg.get_srcComponent()
                return True
            return False  # an attitude alone may be a gimbal's: it names no vehicle
        if sysid != self._locked_sysid:
            return False
        if self._locked_compid is None:
            if mtype == "HEARTBEAT" and msg.autopilot == MAV_AUTOPILOT_INVALID:
                return False
            if mtype in ATTITUDE_TYPES:
                return False  # a gimbal or companion computer of the vehicle sends ATTITUDE too
            self._locked_compid = msg.get_srcComponent()
        # Other components of the vehicle (camera, gimbal) may send ATTITUDE too.
        return msg.get_srcComponent() == self._locked_compid

    def _reset_vehicle_clock(self, count: bool = True) -> None:
        if count:
            self.stats.clock_resets += 1
            log.warning("vehicle clock reset (reboot?): starting a new segment")
        self._last_tb: dict[str, float] = {}
        # per state stream: the vehicle time of a packet that went back by more than reset_s,
        # held until the stream's next packet confirms the reboot or continues the old clock
        self._clock_jump: dict[str, float] = {}
        self._att: tuple | None = None  # (tb, qw, qx, qy, qz, p, q, r)
        self._have_quat_tb = -math.inf
        # latest message of each control stream: (tb, thrust, rx, ry, rz) / (tb, m1..m4)
        self._ctrl: dict[str, tuple | None] = {"ATTITUDE_TARGET": None, "ACTUATOR_OUTPUT_STATUS": None, "SERVO_OUTPUT_RAW": None}
        self._pending: tuple | None = None  # a position cycle waiting for its control messages
        self._vfr: tuple | None = None  # (t_arrival, throttle 0..1)
        self._imu_last: tuple | None = None  # (tb, ax, ay, az, gx, gy, gz)
        self._last_sample_tb = _NAN
        self._break = True

    def _check_time(self, mtype: str, tb: float, state: bool = False) -> bool:
        """Vehicle-time bookkeeping per type; False when the message must be dropped.

        Only the state streams (``state=True``) can declare a clock reset: a
        control stream going back a lot only restarts that stream's own bookkeeping
        (SERVO_OUTPUT_RAW's 32-bit wrap is undone before, ``_servo_clock_s``).
        """
        last = self._last_tb.get(mtype)
        if last is not None:
            if tb == last:
                self.stats.duplicates += 1
                return False
            if tb < last:
                if last - tb > self.reset_s:
                    if state:
                        first = self._clock_jump.get(mtype)
                        if first is None or not first < tb < first + self.reset_s:
                            # one packet on another clock: a reboot only if the next one agrees
                            self._clock_jump[mtype] = tb
                            return False
                        self._reset_vehicle_clock()
                else:
                    self.stats.out_of_order += 1
                    return False
            elif state and self._clock_jump.pop(mtype, None) is not None:
                self.stats.clock_outliers += 1  # the stream went on on its clock: that packet was not a reboot
        self._last_tb[mtype] = tb
        return True

    def _max_age(self) -> float:
        nd = self._nominal_dt
        return 1.0 if nd != nd else max(self.max_age_intervals * nd, 0.005)

    # -- handlers (t is arrival time since t0, s) ---------------------------------------
    def _on_position(self, m: Any, t: float) -> None:
        x, y, z, vx, vy, vz = m.x, m.y, m.z, m.vx, m.vy, m.vz
        if not _finite(x, y, z, vx, vy, vz):
            self.stats.non_finite += 1
            return
        tb = m.time_boot_ms * 0.001
        if not self._check_time("LOCAL_POSITION_NED", tb, state=True):
            return
        self._seen.add("LOCAL_POSITION_NED")
        if self._pending is not None:
            self._finalize()  # the next cycle started: use the control we have
        att = self._att
        if att is None or abs(tb - att[0]) > self._max_age():
            self.stats.stale_state += 1
            self._break = True
            return
        # Each control stream contributes the message nearest in vehicle time to the
        # position: PX4 sends ATTITUDE_TARGET just before LOCAL_POSITION_NED with the same
        # stamp, other senders just after; the motor outputs of the cycle follow it.
        picks = {}
        # Before any control message was seen, wait for one (the first cycle of a sender
        # that puts the control after the position); afterwards unseen streams are absent.
        waiting = all(v is None for v in self._ctrl.values()) and "VFR_HUD" not in self._seen
        for name, last in self._ctrl.items():
            if last is None and waiting:
                picks[name] = [None, False]
            elif last is None or last[0] < tb - 1.0:
                picks[name] = [None, True]  # stream absent or stopped
            elif last[0] >= tb:
                picks[name] = [last, True]
            else:
                picks[name] = [last, False]
                waiting = True
        imu = self._imu_last  # latest at or before the position, checked for freshness in _finalize
        if imu is not None and imu[0] > tb:
            imu = None
        # the vehicle's landed / armed state and estimator flags as of this position message: the row
        # must not depend on which later messages arrive before the cycle is finalised
        status = (self._landed_state, self._armed, self._est_flags)
        self._pending = (t, tb, x, y, z, vx, vy, vz, att, picks, imu, status)
        if not waiting:
            self._finalize()

    def _on_control(self, name: str, msg: tuple) -> None:
        """A control message (vehicle time first): cache it, resolve the pending cycle."""
        self._ctrl[name] = msg
        p = self._pending
        if p is None:
            return
        pick = p[9][name]
        if pick[1]:
            return
        tb_pos = p[1]
        if msg[0] >= tb_pos:
            before = pick[0]
            pick[0] = msg if (before is None or msg[0] - tb_pos <= tb_pos - before[0]) else before
            pick[1] = True
            if all(v[1] for v in p[9].values()):
                self._finalize()
        else:
            pick[0] = msg

    def _finalize(self) -> None:
        """Turn the pending position cycle into a row (or a counted drop)."""
        t, tb, x, y, z, vx, vy, vz, att, picks, imu, (landed, armed, est_flags) = self._pending
        self._pending = None
        max_age = self._max_age()

        def fresh(name: str):
            v = picks[name][0]
            return v if v is not None and abs(tb - v[0]) <= max_age else None

        motors = fresh("ACTUATOR_OUTPUT_STATUS") or fresh("SERVO_OUTPUT_RAW")
        m1 = m2 = m3 = m4 = _NAN
        if motors is not None:
            _, m1, m2, m3, m4 = motors
        at = fresh("ATTITUDE_TARGET")
        rx = ry = rz = _NAN
        if at is not None:
            thrust, rx, ry, rz = at[1], at[2], at[3], at[4]
        elif motors is not None and _finite(m1, m2, m3, m4):
            thrust = 0.25 * (m1 + m2 + m3 + m4)
        elif self._vfr is not None and t - self._vfr[0] <= max(max_age, 1.0):
            thrust = self._vfr[1]
        else:
            self.stats.stale_control += 1
            self._break = True
            return
        if not plausible_state((x, y, z), (vx, vy, vz), att[1:5], att[5:8], thrust):
            self.stats.implausible += 1
            self._break = True
            return
        # Segments: a gap or anything that broke the chain starts a new one.
        dt = tb - self._last_sample_tb
        if dt == dt:
            self._dts.append(dt)
            if len(self._dts) >= 3:
                srt = sorted(self._dts)
                self._nominal_dt = srt[len(srt) // 2]
        # a gap is counted as such even when something else broke the chain too (a stretch of damaged
        # or stale messages that is also a hole in vehicle time: before, it went uncounted)
        nd = self._nominal_dt
        gap = dt == dt and dt > (1.0 if nd != nd else self.gap_factor * nd)
        if gap:
            self.stats.gaps += 1
        new_segment = self._break or dt != dt or gap
        if new_segment:
            self._segment += 1
            self.stats.segments += 1
            dt = _NAN
            self._break = False
        self._last_sample_tb = tb
        self.stats.samples += 1
        self.rows.append((
            t, tb, dt, x, y, z, vx, vy, vz,
            att[1], att[2], att[3], att[4], att[5], att[6], att[7],
            thrust, m1, m2, m3, m4, rx, ry, rz,
            self._segment,
            -1 if landed is None else landed,
            -1 if armed is None else int(armed),
            att[0],
        ) + (imu[1:] + (imu[0],) if imu is not None and tb - imu[0] <= max_age else _NO_IMU) + (est_flags,))

    def _on_attitude_quaternion(self, m: Any, t: float) -> None:
        qw, qx, qy, qz, p, q, r = m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed
        if not _finite(qw, qx, qy, qz, p, q, r):
            self.stats.non_finite += 1
            return
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if abs(n - 1.0) > 0.1:
            self.stats.invalid += 1
            return
        tb = m.time_boot_ms * 0.001
        if not self._check_time("ATTITUDE_QUATERNION", tb, state=True):
            return
        self._seen.add("ATTITUDE_QUATERNION")
        if qw < 0.0:
            n = -n
        self._att = (tb, qw / n, qx / n, qy / n, qz / n, p, q, r)
        self._have_quat_tb = tb

    def _on_attitude(self, m: Any, t: float) -> None:
        roll, pitch, yaw, p, q, r = m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed
        if not _finite(roll, pitch, yaw, p, q, r):
            self.stats.non_finite += 1
            return
        tb = m.time_boot_ms * 0.001
        if not self._check_time("ATTITUDE", tb, state=True):
            return
        self._seen.add("ATTITUDE")
        # ATTITUDE_QUATERNION, when streamed, is the primary source (no Euler singularity).
        if tb - self._have_quat_tb <= 1.0:
            return
        self._att = (tb,) + quat_from_euler_scalar(roll, pitch, yaw) + (p, q, r)

    def _on_attitude_target(self, m: Any, t: float) -> None:
        thrust, rx, ry, rz = m.thrust, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate
        if not _finite(thrust):
            self.stats.non_finite += 1
            return
        tb = m.time_boot_ms * 0.001
        if not self._check_time("ATTITUDE_TARGET", tb):
            return
        self._seen.add("ATTITUDE_TARGET")
        if m.type_mask & 0b111 or not _finite(rx, ry, rz):
            rx = ry = rz = _NAN  # rate setpoint flagged as ignored
        self._on_control("ATTITUDE_TARGET", (tb, thrust, rx, ry, rz))

    def _on_servo(self, m: Any, t: float) -> None:
        tb = self._servo_clock_s(m.time_usec)
        if m.port != 0:
            return
        if not self._check_time("SERVO_OUTPUT_RAW", tb):
            return
        self._seen.add("SERVO_OUTPUT_RAW")
        self._on_control("SERVO_OUTPUT_RAW", (tb, _pwm_to_unit(m.servo1_raw), _pwm_to_unit(m.servo2_raw),
                                              _pwm_to_unit(m.servo3_raw), _pwm_to_unit(m.servo4_raw)))

    def _servo_clock_s(self, time_usec: int) -> float:
        """SERVO_OUTPUT_RAW's stamp on the state streams' vehicle clock (s).

        Its ``time_usec`` is a uint32 count of µs since boot, so it wraps every 4294.97 s
        (71.6 min) while ``time_boot_ms`` does not for 49 days: a vehicle powered up an
        hour before its flight sends wrapped stamps. The wrap count is the one that puts
        the stamp nearest the latest state time; before any state message, none.
        """
        t_s = time_usec * 1e-6
        ref = self._last_tb.get("LOCAL_POSITION_NED")
        if ref is None and self._att is not None:
            ref = self._att[0]
        if ref is None:
            return t_s
        return t_s + round((ref - t_s) / SERVO_CLOCK_PERIOD_S) * SERVO_CLOCK_PERIOD_S

    def _on_actuator_status(self, m: Any, t: float) -> None:
        a = m.actuator
        a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
        if not _finite(a0, a1, a2, a3):
            self.stats.non_finite += 1
            return
        tb = m.time_usec * 1e-6
        if not self._check_time("ACTUATOR_OUTPUT_STATUS", tb):
            return
        self._seen.add("ACTUATOR_OUTPUT_STATUS")
        if max(abs(a0), abs(a1), abs(a2), abs(a3)) > 2.0:  # PWM microseconds
            self._on_control("ACTUATOR_OUTPUT_STATUS", (tb, _pwm_to_unit(a0), _pwm_to_unit(a1), _pwm_to_unit(a2), _pwm_to_unit(a3)))
        else:  # already normalised outputs
            self._on_control("ACTUATOR_OUTPUT_STATUS", (tb,) + tuple(min(max(v, 0.0), 1.0) for v in (a0, a1, a2, a3)))

    def _on_vfr_hud(self, m: Any, t: float) -> None:
        thr = m.throttle
        if not _finite(thr):
            self.stats.non_finite += 1
            return
        self._seen.add("VFR_HUD")
        self._vfr = (t, min(max(thr * 0.01, 0.0), 1.0))

    def _on_heartbeat(self, m: Any, t: float) -> None:
        if m.autopilot == MAV_AUTOPILOT_INVALID:
            return
        self._armed = bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self._mav_type = int(m.type)
        self._autopilot = int(m.autopilot)

    def _on_extended_sys_state(self, m: Any, t: float) -> None:
        self._landed_state = int(m.landed_state)

    def _on_estimator_status(self, m: Any, t: float) -> None:
        r = (m.vel_ratio, m.pos_horiz_ratio, m.pos_vert_ratio, m.mag_ratio, m.hagl_ratio, m.tas_ratio)
        tb = m.time_usec * 1e-6
        if not self._check_time("ESTIMATOR_STATUS", tb):
            return
        self._est_t.append(t)
        self._est_ratios.append(r)
        self._est_flags = int(m.flags)

    def _imu(self, t: float, tb: float, gyro: tuple, acc: tuple, source: str) -> None:
        if not _finite(*gyro, *acc):
            self.stats.non_finite += 1
            return
        self._imu_last = (tb,) + acc + gyro
        if self.collect_imu:
            imu = self.imu
            imu["t_s"].append(t)
            imu["t_boot_s"].append(tb)
            imu["gyro_frd_rad_s"].append(gyro)
            imu["accel_frd_m_s2"].append(acc)
            imu["source"].append(source)

    def _on_highres_imu(self, m: Any, t: float) -> None:
        tb = m.time_usec * 1e-6
        if not self._check_time("HIGHRES_IMU", tb):
            return
        if tb - self._scaled_imu_tb <= 1.0:
            return  # SCALED_IMU (no estimator bias correction) is the primary IMU stream
        self._imu(t, tb, (m.xgyro, m.ygyro, m.zgyro), (m.xacc, m.yacc, m.zacc), "HIGHRES_IMU")

    def _on_scaled_imu(self, m: Any, t: float) -> None:
        tb = m.time_boot_ms * 0.001
        if not self._check_time("SCALED_IMU", tb):
            return
        self._scaled_imu_tb = tb
        g = 9.80665e-3  # mG -> m/s^2
        self._imu(t, tb, (m.xgyro * 1e-3, m.ygyro * 1e-3, m.zgyro * 1e-3), (m.xacc * g, m.yacc * g, m.zacc * g), "SCALED_IMU")

    # -- conversion ---------------------------------------------------------------------
    @staticmethod
    def _row_to_sample(r: tuple) -> Sample:
        # the row's vectors in FLAT_FIELDS order: pos vel q omega (3:16), rate setpoint (21:24),
        # motors (17:21), accel gyro (28:34)
        return Sample.from_flat_fields(r[3:16] + r[21:24] + r[17:21] + r[28:34], r[0], r[16], r[2], r[1], r[24], r[27],
                                       r[34], _NAN, r[35])


def rows_to_arrays(rows: list[tuple]) -> dict[str, np.ndarray]:
    """Aligner rows -> dict of arrays (SampleArrays fields plus ``landed_state``, ``armed``)."""
    a = np.array(rows, dtype=float).reshape(-1, len(ROW_FIELDS))
    return {
        "t_s": a[:, 0],
        "t_boot_s": a[:, 1],
        "dt_s": a[:, 2],
        "pos_ned_m": a[:, 3:6],
        "vel_ned_m_s": a[:, 6:9],
        "q_nb": a[:, 9:13],
        "omega_frd_rad_s": a[:, 13:16],
        "thrust": a[:, 16],
        "motors": a[:, 17:21],
        "rate_sp_frd_rad_s": a[:, 21:24],
        "segment": a[:, 24].astype(np.int64),
        "landed_state": a[:, 25].astype(np.int64),
        "armed": a[:, 26].astype(np.int64),
        "att_t_boot_s": a[:, 27],
        "accel_frd_m_s2": a[:, 28:31],
        "gyro_frd_rad_s": a[:, 31:34],
        "imu_t_boot_s": a[:, 34],
        "est_flags": a[:, 35].astype(np.int64),
    }
