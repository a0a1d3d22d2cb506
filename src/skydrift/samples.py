"""Aligned state/control samples: the canonical input of the detector.

One sample is one control cycle as seen in telemetry: the state x_t (position,
velocity, attitude, body rate) and the control u_t that the autopilot applied in
that cycle.  Readers (``telemetry/``), the alignment step and the built-in
simulator all produce these; the model, the detector and calibration consume them.

Units and frames are in the field names (see ``frames.py``):

* ``t_s``             seconds since the source's first message (log or link clock)
* ``t_boot_s``        vehicle clock (time since boot, s); NaN when the source has none
* ``dt_s``            interval to the previous sample on the vehicle clock (s); NaN at a segment start
* ``pos_ned_m``       position, local NED (m)
* ``vel_ned_m_s``     velocity, local NED (m/s)
* ``q_nb``            attitude, unit quaternion body(FRD)->NED, w-x-y-z
* ``omega_frd_rad_s`` body angular rate, FRD (rad/s)
* ``thrust``          collective thrust, normalized 0..1 as PX4 reports it
* ``motors``          per-motor outputs normalized 0..1 (PX4 quad-X order); NaN if unknown
* ``rate_sp_frd_rad_s`` body-rate setpoint, FRD (rad/s); NaN if unknown
* ``att_t_boot_s``    vehicle time of the attitude/rate part (s) when it comes from
  another message than the position (PX4: ATTITUDE_QUATERNION vs LOCAL_POSITION_NED,
  a few ms apart); the model propagates the rotation over its own interval. NaN =
  same instant as ``t_boot_s``.
* ``segment``         id of the gap-free stretch a sample belongs to; the divergence
  is never computed across two segments (a gap restarts the window).
* ``accel_frd_m_s2``  accelerometer specific force, body FRD (m/s^2), as calibrated by
  the autopilot but without the estimator's bias correction where the stream allows
  it (MAVLink SCALED_IMU before HIGHRES_IMU; ULog sensor_combined; DataFlash IMU[0]);
  NaN if unknown
* ``gyro_frd_rad_s``  gyroscope, body FRD (rad/s), same sources; NaN if unknown
* ``imu_t_boot_s``    vehicle time of that IMU reading (s); NaN if unknown
* ``est_reset_count`` cumulative count of estimator state resets where the log has it
  (ULog vehicle_local_position reset counters); NaN if unknown
* ``est_flags``       last estimator status flags (MAVLink ESTIMATOR_STATUS.flags); -1 if unknown
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Iterable, Iterator

import numpy as np
from numpy.typing import NDArray

from .errors import SampleError

N_MOTORS = 4

_VECTOR_FIELDS: dict[str, int] = {
    "pos_ned_m": 3,
    "vel_ned_m_s": 3,
    "q_nb": 4,
    "omega_frd_rad_s": 3,
    "motors": N_MOTORS,
    "rate_sp_frd_rad_s": 3,
    "accel_frd_m_s2": 3,
    "gyro_frd_rad_s": 3,
}
_SCALAR_FIELDS = ("t_s", "t_boot_s", "dt_s", "thrust", "att_t_boot_s", "imu_t_boot_s", "est_reset_count")
_INT_FIELDS = ("segment", "est_flags")
_STATE_FIELDS = ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s")
FLAT_FIELDS = ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "rate_sp_frd_rad_s", "motors", "accel_frd_m_s2",
               "gyro_frd_rad_s")
"""Order of the vector fields in ``Sample.flat()``: offsets 0, 3, 6, 10, 13, 16, 20, 23 (26 floats)."""
FLAT_SIZE = sum(_VECTOR_FIELDS[f] for f in FLAT_FIELDS)
FLAT_SLICES: dict[str, slice] = {f: slice(a, a + _VECTOR_FIELDS[f]) for f, a in
                                 zip(FLAT_FIELDS, np.cumsum([0] + [_VECTOR_FIELDS[f] for f in FLAT_FIELDS]).tolist())}
"""Where each vector field stands in ``Sample.flat()``."""
_ITER_BLOCK = 4096
"""Samples converted at a time when a ``SampleArrays`` is iterated."""


@dataclass(frozen=True, slots=True)
class Sample:
    """One aligned control cycle (see the module docstring for units and frames)."""

    t_s: float
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    omega_frd_rad_s: NDArray[np.float64]
    thrust: float
    dt_s: float = float("nan")
    t_boot_s: float = float("nan")
    motors: NDArray[np.float64] = field(default_factory=lambda: np.full(N_MOTORS, np.nan))
    rate_sp_frd_rad_s: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    segment: int = 0
    att_t_boot_s: float = float("nan")
    accel_frd_m_s2: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    gyro_frd_rad_s: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    imu_t_boot_s: float = float("nan")
    est_reset_count: float = float("nan")
    est_flags: int = -1
    # cache of ``flat()``; not an __init__ argument, so ``dataclasses.replace`` never carries a stale one
    _flat: tuple[float, ...] | None = field(default=None, init=False, repr=False, compare=False)
    # the same as one float64 array (``flat_array()``), likewise
    _flat_array: NDArray[np.float64] | None = field(default=None, init=False, repr=False, compare=False)

    def flat(self) -> tuple[float, ...]:
        """The vector fields as one tuple of Python floats, in ``FLAT_FIELDS`` order; built once.

        The streaming detector works on Python floats (numpy's per-call cost on 3-vectors
        exceeds its per-sample budget); converting each sample once, here, instead of at
        every use keeps that conversion off the per-transition path.  The arrays of a
        ``Sample`` must not be modified in place after it was first used.

        Raises ``SampleError`` when a vector field does not have its shape.
        """
        f = self._flat
        if f is None:
            parts = []
            for name in FLAT_FIELDS:
                v = getattr(self, name)
                n = _VECTOR_FIELDS[name]
                if not (isinstance(v, np.ndarray) and v.dtype == np.float64 and v.shape == (n,)):
                    v = np.asarray(v, dtype=np.float64)
                    if v.shape != (n,):
                        raise SampleError(f"Sample.{name} must have shape ({n},), got {v.shape}")
                parts.extend(v.tolist())
            f = tuple(parts)
            object.__setattr__(self, "_flat", f)
        return f

    def flat_array(self) -> NDArray[np.float64]:
        """``flat()`` as one float64 array (``FLAT_SIZE``,), built once: the streaming detector hands
        it to the kernel as it is.  Never modify it (nor the sample's arrays, see ``flat``)."""
        a = self._flat_array
        if a is None:
            a = np.array(self.flat(), dtype=np.float64)
            object.__setattr__(self, "_flat_array", a)
        return a

    @classmethod
    def from_flat(cls, flat: tuple[float, ...], *, t_s: float, thrust: float, **scalars) -> "Sample":
        """A sample whose vector fields come as one sequence in ``FLAT_FIELDS`` order (what
        ``flat()`` returns; units and frames as the fields), the other fields as keywords
        (their defaults as the constructor's).

        The streaming paths build every sample this way: one array whose slices are the vector
        fields and which is ``flat_array()``, and the ``flat()`` tuple ready, instead of eight
        arrays converted back to floats.
        The fields are set directly: the frozen dataclass constructor costs more than the rest
        of the sample (about 8 µs of the 16 it took per sample).
        Raises ``SampleError`` when ``flat`` does not hold ``FLAT_SIZE`` values, ``TypeError``
        for a keyword that is not a scalar field.
        """
        values = [scalars.pop(name, default) for name, default in _OTHER_SCALARS]
        if scalars:
            raise TypeError(f"Sample.from_flat: not scalar fields of a Sample: {sorted(scalars)}")
        return cls.from_flat_fields(flat, t_s, thrust, *values)

    @classmethod
    def from_flat_fields(cls, flat: tuple[float, ...], t_s: float, thrust: float, dt_s: float, t_boot_s: float,
                         segment: int, att_t_boot_s: float, imu_t_boot_s: float, est_reset_count: float,
                         est_flags: int) -> "Sample":
        """``from_flat`` with every scalar field given, positionally (what the aligners know for
        each sample): the same sample, without the keyword handling, for the streaming path
        (it builds one sample per control cycle of every vehicle)."""
        a = np.array(flat, dtype=np.float64)
        if a.shape != (FLAT_SIZE,):
            raise SampleError(f"Sample.from_flat needs {FLAT_SIZE} values in FLAT_FIELDS order, got shape {a.shape}")
        # the scalars in ``_OTHER_SCALARS`` order (checked at import below); every field set
        # once, written out: a loop over the names costs a third of the sample
        s = _new_object(cls)
        _set(s, "t_s", t_s)
        _set(s, "thrust", thrust)
        _set(s, "dt_s", dt_s)
        _set(s, "t_boot_s", t_boot_s)
        _set(s, "segment", segment)
        _set(s, "att_t_boot_s", att_t_boot_s)
        _set(s, "imu_t_boot_s", imu_t_boot_s)
        _set(s, "est_reset_count", est_reset_count)
        _set(s, "est_flags", est_flags)
        # the vector fields at their ``FLAT_FIELDS`` offsets (``_FLAT_SLICES``, checked at import below)
        _set(s, "pos_ned_m", a[0:3])
        _set(s, "vel_ned_m_s", a[3:6])
        _set(s, "q_nb", a[6:10])
        _set(s, "omega_frd_rad_s", a[10:13])
        _set(s, "rate_sp_frd_rad_s", a[13:16])
        _set(s, "motors", a[16:20])
        _set(s, "accel_frd_m_s2", a[20:23])
        _set(s, "gyro_frd_rad_s", a[23:26])
        _set(s, "_flat", tuple(a.tolist()))
        _set(s, "_flat_array", a)
        return s

    def state_vector(self) -> NDArray[np.float64]:
        """x_t as one 13-vector: pos(3), vel(3), q_nb(4), omega(3)."""
        return np.concatenate((self.pos_ned_m, self.vel_ned_m_s, self.q_nb, self.omega_frd_rad_s))

    def validate(self) -> "Sample":
        """Raise ``SampleError`` on wrong shapes or non-finite state/time; return self."""
        for name, n in _VECTOR_FIELDS.items():
            v = np.asarray(getattr(self, name))
            if v.shape != (n,):
                raise SampleError(f"Sample.{name} must have shape ({n},), got {v.shape}")
        if not np.isfinite(self.t_s):
            raise SampleError(f"Sample.t_s is not finite: {self.t_s!r}")
        for name in _STATE_FIELDS:
            if not np.all(np.isfinite(getattr(self, name))):
                raise SampleError(f"Sample.{name} has non-finite values: {getattr(self, name)!r}")
        if not np.isfinite(self.thrust):
            raise SampleError(f"Sample.thrust is not finite: {self.thrust!r}")
        qn = float(np.linalg.norm(self.q_nb))
        if abs(qn - 1.0) > 1e-3:
            raise SampleError(f"Sample.q_nb is not a unit quaternion (norm {qn:.6f})")
        return self



_new_object = object.__new__
_set = object.__setattr__  # how the frozen dataclass sets its own fields
_OTHER_SCALARS = tuple((f.name, f.default) for f in fields(Sample)
                       if f.name in _SCALAR_FIELDS + _INT_FIELDS and f.name not in ("t_s", "thrust"))
"""(name, default) of the scalar fields ``Sample.from_flat`` takes as keywords, the constructor's defaults."""
_FLAT_SLICES = tuple((name, sum(_VECTOR_FIELDS[f] for f in FLAT_FIELDS[:k]), sum(_VECTOR_FIELDS[f] for f in FLAT_FIELDS[:k + 1]))
                     for k, name in enumerate(FLAT_FIELDS))
"""(vector field, start, end) of each vector field in the ``flat()`` layout."""
# ``Sample.from_flat_fields`` and ``kernel.gather`` write these layouts out by hand: a change to the fields
# must change them too
if [n for n, _ in _OTHER_SCALARS] != ["dt_s", "t_boot_s", "segment", "att_t_boot_s", "imu_t_boot_s", "est_reset_count",
                                      "est_flags"] or _FLAT_SLICES != (
        ("pos_ned_m", 0, 3), ("vel_ned_m_s", 3, 6), ("q_nb", 6, 10), ("omega_frd_rad_s", 10, 13),
        ("rate_sp_frd_rad_s", 13, 16), ("motors", 16, 20), ("accel_frd_m_s2", 20, 23), ("gyro_frd_rad_s", 23, 26)):
    raise ImportError("skydrift.samples: Sample.from_flat_fields no longer matches the Sample fields")


@dataclass(frozen=True)
class SampleArrays:
    """A whole flight of aligned samples as numpy arrays (N samples, see module docstring).

    Build with ``SampleArrays.from_samples`` or directly from arrays; call
    ``validate()`` before trusting data from outside.
    """

    t_s: NDArray[np.float64]
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    omega_frd_rad_s: NDArray[np.float64]
    thrust: NDArray[np.float64]
    dt_s: NDArray[np.float64] | None = None
    t_boot_s: NDArray[np.float64] | None = None
    motors: NDArray[np.float64] | None = None
    rate_sp_frd_rad_s: NDArray[np.float64] | None = None
    segment: NDArray[np.int64] | None = None
    att_t_boot_s: NDArray[np.float64] | None = None
    accel_frd_m_s2: NDArray[np.float64] | None = None
    gyro_frd_rad_s: NDArray[np.float64] | None = None
    imu_t_boot_s: NDArray[np.float64] | None = None
    est_reset_count: NDArray[np.float64] | None = None
    est_flags: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        n = len(np.asarray(self.t_s))
        fill = {
            "t_boot_s": np.full(n, np.nan),
            "motors": np.full((n, N_MOTORS), np.nan),
            "rate_sp_frd_rad_s": np.full((n, 3), np.nan),
            "segment": np.zeros(n, dtype=np.int64),
            "att_t_boot_s": np.full(n, np.nan),
            "accel_frd_m_s2": np.full((n, 3), np.nan),
            "gyro_frd_rad_s": np.full((n, 3), np.nan),
            "imu_t_boot_s": np.full(n, np.nan),
            "est_reset_count": np.full(n, np.nan),
            "est_flags": np.full(n, -1, dtype=np.int64),
        }
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in fill:
                v = fill[f.name]
            if v is None:
                continue
            dtype = np.int64 if f.name in _INT_FIELDS else np.float64
            object.__setattr__(self, f.name, np.asarray(v, dtype=dtype))
        if self.dt_s is None:
            object.__setattr__(self, "dt_s", _intervals(self.t_boot_clock(), self.segment))

    # -- construction ---------------------------------------------------------------
    @classmethod
    def from_samples(cls, samples: Iterable[Sample]) -> "SampleArrays":
        """Stack single samples into arrays."""
        items = list(samples)
        kw = {}
        for f in fields(cls):
            kw[f.name] = np.array([getattr(s, f.name) for s in items], dtype=np.int64 if f.name in _INT_FIELDS else float)
        if not items:
            for name, n in _VECTOR_FIELDS.items():
                kw[name] = np.zeros((0, n))
        return cls(**kw)

    @classmethod
    def concatenate(cls, parts: Iterable["SampleArrays"]) -> "SampleArrays":
        """Join flights end to end; each part keeps its own segments (never bridged)."""
        parts = [p for p in parts if len(p)]
        if not parts:
            raise SampleError("nothing to concatenate")
        kw = {}
        offset = 0
        segs = []
        for p in parts:
            segs.append(p.segment - p.segment.min() + offset)
            offset = int(segs[-1].max()) + 1
        for f in fields(cls):
            if f.name == "segment":
                kw[f.name] = np.concatenate(segs)
            else:
                kw[f.name] = np.concatenate([getattr(p, f.name) for p in parts])
        return cls(**kw)

    # -- access -----------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def __iter__(self) -> Iterator[Sample]:
        # The vector fields joined into flat rows a block at a time (one array per block), each
        # sample built from its row (``Sample.from_flat``), scalars converted once per block.
        n = len(self)
        shaped = all(getattr(self, name).shape == (n, _VECTOR_FIELDS[name]) for name in FLAT_FIELDS)
        for b0 in range(0, n, _ITER_BLOCK):
            b1 = min(n, b0 + _ITER_BLOCK)
            sca = {name: getattr(self, name)[b0:b1].tolist() for name in _SCALAR_FIELDS + _INT_FIELDS}
            if shaped:
                rows = np.concatenate([getattr(self, name)[b0:b1] for name in FLAT_FIELDS], axis=1)
                for i in range(b1 - b0):
                    yield Sample.from_flat(rows[i], **{name: v[i] for name, v in sca.items()})
            else:
                # misshapen fields (a flight not validated) are left to ``Sample.flat()``, which names them
                vec = {name: getattr(self, name)[b0:b1] for name in _VECTOR_FIELDS}
                for i in range(b1 - b0):
                    yield Sample(**{name: v[i].copy() for name, v in vec.items()}, **{name: v[i] for name, v in sca.items()})

    def sample(self, i: int) -> Sample:
        """The i-th sample as a ``Sample``."""
        return Sample(**{f.name: (getattr(self, f.name)[i].copy() if f.name in _VECTOR_FIELDS else getattr(self, f.name)[i].item()) for f in fields(self)})

    def slice(self, start: int | None = None, stop: int | None = None) -> "SampleArrays":
        """Samples ``start:stop`` (a view-like copy)."""
        sl = slice(start, stop)
        return replace(self, **{f.name: getattr(self, f.name)[sl] for f in fields(self)})

    def select(self, mask: NDArray[np.bool_]) -> "SampleArrays":
        """Keep the samples where ``mask`` is true; removed runs split segments (gaps are marked).

        The kept samples' segments are numbered 0, 1, ... in order (what a live monitor's warnings
        report for the same stretches)."""
        mask = np.asarray(mask, dtype=bool)
        seg = self.segment.copy()
        # A dropped run between two kept samples is a gap: give what follows a new segment id.
        new_seg = np.cumsum(np.concatenate(([0], (~mask[:-1] & mask[1:]).astype(np.int64)))) if len(mask) else seg
        seg = seg * (len(mask) + 1) + new_seg
        _, kept = np.unique(seg[mask], return_inverse=True)
        out = {f.name: getattr(self, f.name)[mask] for f in fields(self)}
        out["segment"] = kept.reshape(-1).astype(np.int64)
        out["dt_s"] = None
        return SampleArrays(**out)

    def t_boot_clock(self) -> NDArray[np.float64]:
        """Vehicle clock where known, else ``t_s``: the clock intervals are measured on."""
        if self.t_boot_s is None or np.all(np.isnan(self.t_boot_s)):
            return self.t_s
        return np.where(np.isnan(self.t_boot_s), self.t_s, self.t_boot_s)

    def rotation_dt_s(self) -> NDArray[np.float64]:
        """Interval of the attitude/rate part to the previous sample (s): from
        ``att_t_boot_s`` where both ends have it and it does not go back, else ``dt_s``."""
        dt_att = np.full(len(self), np.nan)
        if len(self) > 1:
            dt_att[1:] = np.diff(self.att_t_boot_s)
        return np.where(np.isfinite(dt_att) & (dt_att >= 0), dt_att, self.dt_s)

    def transition_intervals_s(self) -> NDArray[np.float64]:
        """The interval (s) that ends each valid transition (``transition_mask``), in order."""
        return self.dt_s[self.transition_mask().nonzero()[0] + 1]

    def state_matrix(self) -> NDArray[np.float64]:
        """x_t for all samples, (N, 13): pos, vel, q_nb, omega."""
        return np.concatenate((self.pos_ned_m, self.vel_ned_m_s, self.q_nb, self.omega_frd_rad_s), axis=1)

    def transition_mask(self) -> NDArray[np.bool_]:
        """Boolean (N,): true at i when (x_i, u_i) -> x_{i+1} is a valid transition (same segment)."""
        m = np.zeros(len(self), dtype=bool)
        if len(self) > 1:
            m[:-1] = (self.segment[1:] == self.segment[:-1]) & np.isfinite(self.dt_s[1:]) & (self.dt_s[1:] > 0)
        return m

    @property
    def duration_s(self) -> float:
        """Time from the first sample to the last (s), gaps between segments included."""
        return float(self.t_s[-1] - self.t_s[0]) if len(self) else 0.0

    @property
    def covered_s(self) -> float:
        """Time covered by the gap-free stretches (s, vehicle clock): the intervals of the valid
        transitions, summed; what lies between segments (ground time between flights, link
        outages) is not counted.  The flight time behind a calibration's false-alarm rate, and
        every "airborne s" the commands print."""
        if len(self) < 2:
            return 0.0
        return float(np.nansum(np.where(self.transition_mask(), np.roll(self.dt_s, -1), 0.0)))

    @property
    def median_dt_s(self) -> float:
        """Median sample interval (s), NaN with fewer than two samples."""
        d = self.dt_s[np.isfinite(self.dt_s)]
        return float(np.median(d)) if d.size else float("nan")

    def validate(self) -> "SampleArrays":
        """Raise ``SampleError`` on wrong shapes, non-finite state or non-increasing time."""
        n = len(self)
        for name in _SCALAR_FIELDS + _INT_FIELDS:
            v = getattr(self, name)
            if v.shape != (n,):
                raise SampleError(f"SampleArrays.{name} must have shape ({n},), got {v.shape}")
        for name, k in _VECTOR_FIELDS.items():
            v = getattr(self, name)
            if v.shape != (n, k):
                raise SampleError(f"SampleArrays.{name} must have shape ({n}, {k}), got {v.shape}")
        for name in _STATE_FIELDS + ("t_s", "thrust"):
            bad = ~np.isfinite(getattr(self, name))
            if bad.any():
                idx = int(np.argwhere(bad)[0][0])
                raise SampleError(f"SampleArrays.{name} has non-finite values (first at sample {idx})")
        qn = np.sqrt(np.einsum("ij,ij->i", self.q_nb, self.q_nb))
        if n and np.max(np.abs(qn - 1.0)) > 1e-3:
            raise SampleError(f"SampleArrays.q_nb is not unit norm (sample {int(np.argmax(np.abs(qn - 1)))})")
        same = self.segment[1:] == self.segment[:-1]
        clock = self.t_boot_clock()
        back = same & (np.diff(clock) <= 0)
        if back.any():
            i = int(np.argwhere(back)[0][0]) + 1
            raise SampleError(f"time does not increase within a segment at sample {i} ({clock[i-1]} -> {clock[i]} s)")
        return self


def nominal_interval_s(intervals_s) -> float:
    """The stream's nominal sample interval (s): the mean of the intervals, leaving out
    those above twice the median (gaps, dropped messages).

    Not the median itself: PX4 stamps 50 Hz messages on a 4 ms grid, so single
    intervals are 16, 20 or 24 ms and the median of a short stretch can be any of them.
    """
    d = np.asarray(intervals_s, dtype=float)
    d = d[np.isfinite(d) & (d > 0)]
    if not d.size:
        return float("nan")
    return float(d[d <= 2.0 * np.median(d)].mean())


def _intervals(clock: NDArray[np.float64], segment: NDArray[np.int64]) -> NDArray[np.float64]:
    """dt to the previous sample of the same segment, NaN at segment starts."""
    dt = np.full(clock.shape, np.nan)
    if clock.size > 1:
        d = np.diff(clock)
        dt[1:] = np.where(segment[1:] == segment[:-1], d, np.nan)
    return dt
