"""One-step consistency residuals beyond the state prediction: the default rule's evidence.

The paper's divergence compares the arriving state with the model's prediction
(``drift.residuals_batch``: position, velocity, attitude, rate).  Standard telemetry
allows more one-step checks, each a *group* of residuals with its own nominal scale:

* ``specific_force`` (m/s^2, body FRD): the accelerometer against the model's
  thrust + drag specific force at the arriving sample.  With a calibration fit
  (``SpecificForceFit``: per body axis a linear rotor drag in body-frame velocity, the
  thrust gain as the accelerometer sees it, and the sensor's constant offset, by least
  squares on nominal flights) ``f_b = (-d_x v_bx + b_x, -d_y v_by + b_y, -k_z thrust -
  d_z v_bz + b_z)``; without one, the state model's ``-k_T thrust e_z - R_nb^T (c ⊙ v)``.  An accelerometer bias appears here in full and at once, while
  the estimator absorbs it as an attitude error and the state residuals only see it
  slowly (PX4 SITL: the bias is invisible in the velocity residual for 10-20 s).
* ``angular_rate`` (rad/s, body FRD): the gyroscope (without the estimator's bias
  correction, MAVLink SCALED_IMU) against the estimator's body rate: their
  difference is the estimator's gyro-bias estimate, which follows a gyro bias ramp.
* ``kinematics`` (m, NED): the estimator's position increment against its own mean
  velocity, ``p_{t+1} - p_t - (v_t + v_{t+1}) dt / 2``.  Flight dynamics cannot
  break this identity; estimator corrections (GNSS fusion steps, resets) do.  A
  transition whose kinematic residual exceeds ``CORRECTION_SIGMA`` nominal RMS, or
  whose estimator reset counter changed, is recognised as an *estimator correction*:
  counted, reported, and neutralised (residual 0) in the kinematics and velocity
  groups instead of counting as attack evidence.
* ``timing`` (sqrt(nat)): the surprise of the vehicle-clock interval between two
  samples under the interval distribution of the nominal flights (``timing``):
  control-loop jitter shows in when the autopilot publishes its state, before it
  moves the vehicle.
* ``motor_balance`` (dimensionless, body FRD): the roll, pitch and yaw torque that the
  motor outputs produce, as a fraction of their collective (thrust ~ u^2 per rotor,
  ``motor_torque_fraction``), minus its nominal mean.  A damaged propeller or a weak
  motor makes the controller run that motor persistently harder for the same thrust: a
  steady differential output that averages out of no manoeuvre (ArduPilot's log
  review checks the same motor imbalance).  Calibration learns the vehicle's own
  nominal offset (centre of gravity, motor spread).

A group whose streams are absent from a flight (no IMU messages, no vehicle clock) is
*absent*: reported as such, never scored as zero.  Single missing values inside a
present group are neutral (residual 0) and counted.

``group_residuals`` is the batch form (whole flights, numpy) and
``transition_residuals`` the scalar twin for the streaming detector; tests assert
they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from . import frames, kernel
from .model import ModelParams
from .samples import FLAT_SLICES, Sample, SampleArrays
from .timing import IntervalModel

Array = NDArray[np.float64]

STATE_GROUPS = ("position", "velocity", "attitude", "rate")
"""The paper's state-residual groups (``drift.GROUPS``), in residual order."""
EXTRA_GROUPS = ("kinematics", "specific_force", "angular_rate", "timing", "motor_balance")
"""Consistency groups of this module."""
DEFAULT_GROUPS = ("velocity", "attitude", "rate", "kinematics", "specific_force", "angular_rate", "timing")
"""Groups the default rule scores.  ``position`` is left to the paper rule: its residual
is the kinematic residual plus the model's acceleration term, and its nominal
outliers are the estimator's corrections, which ``kinematics`` recognises."""
OPTIONAL_GROUPS = ("motor_balance",)
"""Groups a profile scores only when asked (``skydrift calibrate --with-group``).  ``motor_balance``
finds actuator faults (ArduPilot prop damage: 25 mm cuts 2 of 3 flights warned, none without it) but
its nominal excursions raise the combined alarm level for every other group (PX4 SITL: h 15 -> 30,
IMU-bias median delay 8.4 -> 10.4 s, jitter 7.6 -> 9.4 s); so it is a choice for vehicles whose
expected faults are actuator faults, not a default."""
GROUP_DIMS = {"position": 3, "velocity": 3, "attitude": 3, "rate": 3, "kinematics": 3,
              "specific_force": 3, "angular_rate": 3, "timing": 1, "motor_balance": 3}
GROUP_UNITS = {"position": "m", "velocity": "m/s", "attitude": "rad", "rate": "rad/s", "kinematics": "m",
               "specific_force": "m/s^2", "angular_rate": "rad/s", "timing": "sqrt(nat)",
               "motor_balance": "1"}
CORRECTION_SIGMA = 8.0
"""A kinematic residual above this many nominal RMS is an estimator correction."""
PRESENT_FRACTION = 0.5
"""A group is present in a flight when its streams cover at least this fraction of transitions."""


@dataclass
class GroupResiduals:
    """Residuals of every group over a flight (batch), one row per sample.

    Attributes
    ----------
    residuals : dict group -> (N, d) array; row i is the transition (i-1) -> i, NaN
        where no valid transition ends at i.
    valid : (N,) bool, a valid transition ends at i.
    present : dict group -> bool (the group's streams exist in this flight).
    missing : dict group -> (N,) bool, the group's input was missing at a valid transition
        (residual set to 0, neutral).
    corrections : (N,) bool, estimator corrections recognised (see the module docstring).
    """

    residuals: dict[str, Array]
    valid: NDArray[np.bool_]
    present: dict[str, bool]
    missing: dict[str, NDArray[np.bool_]]
    corrections: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))


@dataclass(frozen=True)
class SpecificForceFit:
    """Accelerometer model fitted on nominal flights (see the module docstring); SI units.

    ``coef = (d_x, b_x, d_y, b_y, k_z, d_z, b_z)``: drag (1/s), offsets (m/s^2), thrust gain (m/s^2).
    """

    coef: tuple[float, float, float, float, float, float, float]

    def predict(self, q_nb: Array, vel_ned_m_s: Array, thrust: Array) -> Array:
        """Model specific force (N, 3), body FRD (m/s^2)."""
        dx, bx, dy, by, kz, dz, bz = self.coef
        vb = frames.rotate_ned_to_frd(q_nb, vel_ned_m_s)
        return np.column_stack((-dx * vb[:, 0] + bx, -dy * vb[:, 1] + by, -kz * np.asarray(thrust) - dz * vb[:, 2] + bz))


def fit_specific_force(accel: Array, q_nb: Array, vel_ned_m_s: Array, thrust: Array) -> SpecificForceFit:
    """Least-squares ``SpecificForceFit`` from nominal accelerometer readings (rows with NaN are left out)."""
    ok = np.isfinite(accel).all(axis=1) & np.isfinite(thrust) & np.isfinite(vel_ned_m_s).all(axis=1)
    if ok.sum() < 20:
        raise ValueError("too few accelerometer readings to fit the specific-force model")
    vb = frames.rotate_ned_to_frd(q_nb[ok], vel_ned_m_s[ok])
    a = accel[ok]
    one = np.ones(len(a))
    cx = np.linalg.lstsq(np.column_stack((-vb[:, 0], one)), a[:, 0], rcond=None)[0]
    cy = np.linalg.lstsq(np.column_stack((-vb[:, 1], one)), a[:, 1], rcond=None)[0]
    cz = np.linalg.lstsq(np.column_stack((-np.asarray(thrust)[ok], -vb[:, 2], one)), a[:, 2], rcond=None)[0]
    return SpecificForceFit(tuple(float(c) for c in (*cx, *cy, *cz)))  # type: ignore[arg-type]


def specific_force_model(params: ModelParams, q_nb: Array, vel_ned_m_s: Array, thrust: Array) -> Array:
    """Model specific force in the body frame (m/s^2, FRD): ``-k_T thrust e_z - R^T (c ⊙ v)``."""
    drag = np.array([params.drag_xy_per_s, params.drag_xy_per_s, params.drag_z_per_s])
    f = -frames.rotate_ned_to_frd(q_nb, drag * np.asarray(vel_ned_m_s, dtype=float))
    f[..., 2] -= params.thrust_accel_m_s2 * np.asarray(thrust, dtype=float)
    return f


def group_residuals(samples: SampleArrays, params: ModelParams, state_residuals: Array, valid: NDArray[np.bool_],
                    kinematic_scale_m: float | None = None,
                    sf_fit: SpecificForceFit | None = None, interval_model: IntervalModel | None = None,
                    motor_offset: tuple[float, float, float] | None = None) -> GroupResiduals:
    """Residuals of every group (state groups from ``state_residuals``, (N, 12)).

    Parameters
    ----------
    samples : the flight.
    params : fitted model parameters (k_T, drag).
    state_residuals : (N, 12) x_t - x̂_t from the detector (NaN where invalid).
    valid : (N,) a valid transition ends at sample i.
    kinematic_scale_m : nominal RMS of the kinematic residual (m); with it, estimator
        corrections are recognised (``CORRECTION_SIGMA``); None (calibration's first
        pass) recognises only reset-counter changes.
    sf_fit : the calibrated accelerometer model; None = the state model's thrust + drag.
    interval_model : the nominal interval distribution (``timing``); None = timing absent.
    motor_offset : nominal mean of ``motor_torque_fraction`` (``motor_balance``); None = absent.
    """
    n = len(samples)
    res: dict[str, Array] = {}
    for k, g in enumerate(STATE_GROUPS):
        res[g] = state_residuals[:, 3 * k:3 * k + 3]
    dt = samples.dt_s
    kin = np.full((n, 3), np.nan)
    p, v = samples.pos_ned_m, samples.vel_ned_m_s
    kin[1:] = p[1:] - p[:-1] - 0.5 * (v[1:] + v[:-1]) * dt[1:, None]
    res["kinematics"] = kin
    f_model = (sf_fit.predict(samples.q_nb, v, samples.thrust) if sf_fit is not None
               else specific_force_model(params, samples.q_nb, v, samples.thrust))
    res["specific_force"] = samples.accel_frd_m_s2 - f_model
    res["angular_rate"] = samples.gyro_frd_rad_s - samples.omega_frd_rad_s
    res["timing"] = timing_residuals(samples, interval_model)
    res["motor_balance"] = (motor_torque_fraction(samples.motors, params) - np.asarray(motor_offset)
                            if motor_offset is not None else np.full((n, 3), np.nan))
    present: dict[str, bool] = {}
    missing: dict[str, NDArray[np.bool_]] = {}
    for g, r in res.items():
        fin = finite_rows(r)
        present[g] = is_present(g, fin, valid)
        missing[g] = (valid & ~fin) if present[g] else np.zeros(n, dtype=bool)
        res[g] = mask_group_residual(r, valid, fin)
    corr = np.zeros(n, dtype=bool)
    rc = samples.est_reset_count
    if np.isfinite(rc).any():
        d_rc = np.zeros(n)
        d_rc[1:] = np.diff(rc)
        corr |= valid & np.isfinite(d_rc) & (d_rc != 0)
    if kinematic_scale_m is not None and kinematic_scale_m > 0:
        k2 = res["kinematics"] ** 2
        kn = np.sqrt((k2[:, 0] + k2[:, 1] + k2[:, 2]) / 3.0) / kinematic_scale_m  # = np.sum(axis=1), faster
        corr |= valid & (kn > CORRECTION_SIGMA)
    if corr.any():
        for g in ("kinematics", "velocity"):
            res[g] = np.where(corr[:, None], 0.0, res[g])
    return GroupResiduals(residuals=res, valid=valid, present=present, missing=missing, corrections=corr)


def present_by_count(n_finite: int, n_valid: int) -> bool:
    """The presence rule: a group's input was finite at ``PRESENT_FRACTION`` of ``n_valid`` transitions."""
    return n_finite >= PRESENT_FRACTION * max(n_valid, 1)


def is_present(group: str, finite: NDArray[np.bool_], valid: NDArray[np.bool_]) -> bool:
    """A group's streams exist in a flight: its input is finite at ``PRESENT_FRACTION`` of the valid
    transitions (the state groups always are)."""
    if group not in EXTRA_GROUPS:
        return True
    return present_by_count(int(np.count_nonzero(finite & valid)), int(np.count_nonzero(valid)))


_SENSOR_INPUT = {"specific_force": "accel_frd_m_s2", "angular_rate": "gyro_frd_rad_s", "motor_balance": "motors"}
"""The ``Sample`` field each sensor group's residual needs (``motor_balance``: through
``motor_torque_fraction`` in ``present_groups``)."""


class StreamPresence:
    """``present_groups`` for a stream: counts, transition by transition, where each group's input
    is finite, and names the groups the flight lacks so far by the same rule (``present_by_count``).

    Both faces of the detector score a missing input as neutral (a live one cannot look ahead);
    the streaming face reports a group absent through this count, the batch face by
    ``present_groups`` on the whole flight.
    """

    def __init__(self, groups: tuple[str, ...]) -> None:
        self._sensors = tuple((g, FLAT_SLICES[f].start, FLAT_SLICES[f].stop) for g, f in _SENSOR_INPUT.items() if g in groups)
        self._timing = "timing" in groups
        self.n_valid = 0
        self.n_finite = {g: 0 for g, _, _ in self._sensors} | ({"timing": 0} if self._timing else {})

    def update(self, flat: tuple[float, ...], t_boot_s: float) -> None:
        """Count one valid transition ending in the sample whose ``Sample.flat()`` is ``flat``."""
        self.n_valid += 1
        n = self.n_finite
        for g, lo, hi in self._sensors:
            if math.isfinite(sum(flat[lo:hi])):  # NaN and inf propagate through the sum
                n[g] += 1
        if self._timing and math.isfinite(t_boot_s):
            n["timing"] += 1

    def absent(self) -> tuple[str, ...]:
        """Groups whose input was finite at fewer than ``PRESENT_FRACTION`` of the transitions so far."""
        return tuple(sorted(g for g, k in self.n_finite.items() if not present_by_count(k, self.n_valid)))


def present_groups(samples: SampleArrays, valid: NDArray[np.bool_], params: ModelParams,
                   interval_model: IntervalModel | None = None,
                   motor_offset: tuple[float, float, float] | None = None) -> dict[str, bool]:
    """``group_residuals(...).present`` from the input streams alone, without computing the residuals:
    a group's residual is finite exactly where its inputs are (the state of validated samples always is)."""
    n = len(samples)
    fin = {
        "kinematics": np.isfinite(samples.dt_s),
        **{g: finite_rows(getattr(samples, _SENSOR_INPUT[g])) for g in ("specific_force", "angular_rate")},
        "timing": (np.isfinite(samples.t_boot_s) if interval_model is not None else np.zeros(n, dtype=bool)),
        "motor_balance": (finite_rows(motor_torque_fraction(samples.motors, params)) if motor_offset is not None
                          else np.zeros(n, dtype=bool)),
    }
    return {g: is_present(g, fin.get(g, np.ones(n, dtype=bool)), valid) for g in GROUP_DIMS}


def mask_group_residual(residual: Array, valid: NDArray[np.bool_], finite: NDArray[np.bool_] | None = None) -> Array:
    """A group's (N, d) residuals as the detector scores them: a valid transition whose input is
    missing (any non-finite component) is neutral (0), an invalid transition is NaN.

    ``finite``: ``finite_rows(residual)`` when the caller has it already."""
    fin = finite_rows(residual) if finite is None else finite
    v = np.asarray(valid, dtype=bool)
    # a copy with the few masked rows overwritten: the values of np.where(v & fin, r, where(v, 0, nan)), in fewer passes
    out = np.array(residual, dtype=np.float64)
    out[np.flatnonzero(v & ~fin)] = 0.0
    out[np.flatnonzero(~v)] = np.nan
    return out


def finite_rows(residual: Array) -> NDArray[np.bool_]:
    """(N,) all components of the row finite: ``isfinite(r).all(axis=1)``, column by column
    (a reduction over an axis of 3 costs more per row than the test itself)."""
    r = np.asarray(residual)
    fin = np.isfinite(r[:, 0])
    for c in range(1, r.shape[1]):
        fin &= np.isfinite(r[:, c])
    return fin


def motor_torque_fraction(motors: Array, params: ModelParams) -> Array:
    """(N, 3) body torque (roll, pitch, yaw; FRD) of the motor outputs over their collective (dimensionless).

    Rotor thrust is taken as u^2 of the normalised output u (the model's thrust law);
    ``params.torque_matrix()`` maps it to torque, divided by the collective sum u^2 and the
    mean arm length.  NaN where an output is missing or the collective is (near) zero.
    """
    u = np.asarray(motors, dtype=float)
    n_rot = len(params.rotor_xy_m)
    if u.ndim != 2 or u.shape[1] != n_rot:
        return np.full((len(u), 3), np.nan)
    t = u * u
    tot = t.sum(axis=1)
    arm = float(np.mean(np.hypot(*np.asarray(params.rotor_xy_m, dtype=float).T)))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (t @ params.torque_matrix().T) / (tot * arm)[:, None]
    return np.where((tot > 1e-6)[:, None], out, np.nan)


def timing_residuals(samples: SampleArrays, interval_model: IntervalModel | None) -> Array:
    """(N, 1) ``timing`` residual sqrt(-ln p(dt)) (sqrt(nat)); NaN without a vehicle clock or a model."""
    n = len(samples)
    if interval_model is None or not np.isfinite(samples.t_boot_s).any():
        return np.full((n, 1), np.nan)
    r = np.sqrt(interval_model.surprise_batch(samples.dt_s))
    return np.where(np.isfinite(samples.t_boot_s), r, np.nan)[:, None]


def transition_residuals(prev: Sample, cur: Sample, dt_s: float, params_kt: float, drag: tuple[float, float, float],
                         sf_coef: tuple[float, ...] | None = None, interval_model: IntervalModel | None = None,
                         motor_map: tuple[tuple[float, ...], ...] | None = None
                         ) -> tuple[list[float], list[float], list[float], float, list[float]]:
    """Scalar twin of ``group_residuals`` for one transition: kinematics, specific force,
    angular rate (3 floats each, NaN when the input is missing) and timing.

    ``params_kt`` is k_T (m/s^2), ``drag`` the NED drag coefficients (1/s), ``sf_coef``
    the ``SpecificForceFit`` coefficients (None: the state model's), ``interval_model`` the
    nominal interval distribution (None: timing NaN), ``motor_map`` the rows of
    ``torque_matrix() / arm`` followed by the nominal offset (None: motor balance NaN).
    """
    return transition_residuals_flat(prev.flat(), cur.flat(), cur.thrust, cur.t_boot_s, dt_s, params_kt, drag, sf_coef,
                                     interval_model, motor_map)


def transition_residuals_flat(x0: tuple[float, ...], x1: tuple[float, ...], thrust: float, t_boot_s: float, dt_s: float,
                              params_kt: float, drag: tuple[float, float, float], sf_coef: tuple[float, ...] | None = None,
                              interval_model: IntervalModel | None = None,
                              motor_map: tuple[tuple[float, ...], ...] | None = None
                              ) -> tuple[list[float], list[float], list[float], float, list[float]]:
    """``transition_residuals`` on the two samples' ``Sample.flat()`` tuples (``kernel.consistency``, the
    streaming detector's form); ``thrust`` and ``t_boot_s`` are the arriving sample's."""
    mm = None
    if motor_map is not None and len(motor_map[0]) == len(x1[16:20]):
        mm = [list(row) for row in motor_map[:3]]
    P, I, log_prob = kernel.pack(
        thrust_accel_m_s2=params_kt, drag_ned_per_s=drag, rate_tau_s=(1.0, 1.0, 1.0), motor_ang_accel=np.zeros((3, 4)),
        ang_accel_offset_rad_s2=(0.0, 0.0, 0.0), gravity_m_s2=0.0, weights=np.ones(12), square_cap=math.inf,
        window_samples=1,
        evidence={"components": [], "groups": [], "width": kernel.PAPER_COLS, "kinematic_scale_m": 0.0,
                  "correction_sigma": CORRECTION_SIGMA, "hover_thrust": 0.0, "specific_force_fit": sf_coef,
                  "motor_map": mm, "motor_offset": None if mm is None else motor_map[3],
                  "interval": None if interval_model is None else (interval_model.bin_s, interval_model.max_interval_s,
                                                                   interval_model.neutral_surprise, interval_model.log_prob),
                  "z_cap": 0.0, "z_abrupt": 0.0, "kappa": 0.0, "dt_cap_s": 0.0})
    out = np.full(kernel.N_SRC, np.nan)
    kernel.consistency(np.asarray(x0, dtype=float), np.asarray(x1, dtype=float), float(thrust), float(t_boot_s), float(dt_s),
                       P, I, log_prob, out)
    o = out.tolist()
    kin, sf, ar, timing, mb = o[12:15], o[15:18], o[18:21], o[21], o[22:25]
    return kin, sf, ar, timing, mb
