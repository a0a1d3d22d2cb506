"""The simplified multirotor prediction model x̂_{t+1} = f(x_t, u_t) (paper eq. 1).

The paper only says f is "a standard discrete-time multirotor model incorporating
thrust-based acceleration, rotational dynamics, and gravity".  Ours, over one
telemetry interval dt (all SI, NED world, FRD body):

* translation: ``a = -k_T * thrust * z_b + g e_z - c ⊙ v`` where ``z_b`` is the body
  down axis in NED, ``k_T`` the acceleration per unit normalized thrust (m/s^2) and
  ``c = (c_xy, c_xy, c_z)`` a linear drag (1/s); ``v' = v + a dt``,
  ``p' = p + v dt + a dt^2 / 2``.
* rotation, chosen by ``rate_model``:

  - ``"setpoint"``: first-order response of the body rate to the rate setpoint,
    ``w' = w_sp + (w - w_sp) exp(-dt / tau)`` per axis;
  - ``"motors"``: torques from the per-motor outputs through the quad-X geometry,
    ``w' = w + dt * (G ⊙ J^-1 tau(motors) + b)`` with a fitted per-axis gain ``G`` and
    offset ``b`` (absorbs trim and the unknown output-to-speed curve);
  - ``"hold"``: constant rate (``w' = w``), when the telemetry carries no control
    of the rotation;
  - ``"auto"``: the first of these that the samples support (calibration: those that 90 % of
    the calibration samples support, stored resolved in the profile; a detector given an
    unresolved profile decides on the first valid transition, live and in replay alike).

* attitude: ``q' = q ⊗ exp((w + w') dt / 4)``, i.e. the mean rate over the step.

Parameters that cannot be known a priori (``k_T``, drag, ``tau``, ``G``, ``b``) are
fitted from nominal flights by linear least squares (``fit_model_params``).

Two implementations of ``f`` exist on purpose: a vectorized numpy one for whole
flights (batch, > 1e6 samples/s) and a scalar one on Python floats for the
streaming detector, where numpy's per-call overhead on 3-vectors would cost more
than the whole 20 us budget.  Tests assert they agree to 1e-9.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from . import frames, kernel
from .errors import SampleError
from .frames import GRAVITY_M_S2
from .samples import Sample, SampleArrays

RateModel = Literal["auto", "setpoint", "motors", "hold"]
RATE_MODELS = ("auto", "setpoint", "motors", "hold")

# PX4 quad-X motor order (FRD body): 1 front-right, 2 rear-left, 3 front-left, 4 rear-right;
# +1 = spins counter-clockwise seen from above (reaction torque about +z down).
QUAD_X_SIGNS_XY = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])
QUAD_X_SPIN = np.array([1.0, 1.0, -1.0, -1.0])


@dataclass(frozen=True)
class ModelParams:
    """Vehicle constants (a priori) and fitted parameters of the prediction model.

    Attributes
    ----------
    vehicle : preset name the constants come from.
    mass_kg : vehicle mass (kg).
    inertia_kg_m2 : principal inertia (Jxx, Jyy, Jzz) in FRD (kg m^2).
    rotor_xy_m : rotor positions (4, 2) in FRD (m), PX4 quad-X order.
    rotor_spin : +1 counter-clockwise seen from above, per rotor.
    motor_constant_n_per_rad2_s2 : thrust per squared rotor speed (N/(rad/s)^2).
    moment_constant_m : yaw moment per unit thrust (m).
    max_rotor_speed_rad_s : rotor speed at output 1.0 (rad/s).
    thrust_accel_m_s2 : k_T, specific thrust per unit normalized thrust (m/s^2); fitted.
    drag_xy_per_s, drag_z_per_s : linear drag coefficients (1/s); fitted.
    rate_tau_s : first-order body-rate time constant per FRD axis (s); fitted.
    torque_gain : per-axis gain on J^-1 tau(motors) (-); fitted.
    torque_offset_rad_s2 : per-axis angular acceleration offset (rad/s^2); fitted.
    rate_model : which rotational model to use (see module docstring).
    """

    vehicle: str = "x500"
    mass_kg: float = 2.0
    inertia_kg_m2: tuple[float, float, float] = (0.02167, 0.02167, 0.04)
    rotor_xy_m: tuple[tuple[float, float], ...] = tuple(tuple(r) for r in (QUAD_X_SIGNS_XY * 0.174).tolist())
    rotor_spin: tuple[float, ...] = tuple(QUAD_X_SPIN.tolist())
    motor_constant_n_per_rad2_s2: float = 8.54858e-6
    moment_constant_m: float = 0.016
    max_rotor_speed_rad_s: float = 1000.0
    thrust_accel_m_s2: float = float("nan")
    drag_xy_per_s: float = 0.0
    drag_z_per_s: float = 0.0
    rate_tau_s: tuple[float, float, float] = (0.05, 0.05, 0.1)
    torque_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    torque_offset_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_model: str = "auto"

    def __post_init__(self) -> None:
        if self.rate_model not in RATE_MODELS:
            raise ValueError(f"rate_model must be one of {RATE_MODELS}, got {self.rate_model!r}")
        if not math.isfinite(self.thrust_accel_m_s2):
            object.__setattr__(self, "thrust_accel_m_s2", self.max_specific_thrust_m_s2)

    @property
    def max_specific_thrust_m_s2(self) -> float:
        """All rotors at full speed, divided by mass (m/s^2): the a-priori k_T."""
        n = len(self.rotor_xy_m)
        return n * self.motor_constant_n_per_rad2_s2 * self.max_rotor_speed_rad_s**2 / self.mass_kg

    @property
    def hover_thrust(self) -> float:
        """Normalized thrust that balances gravity in level flight (-)."""
        return GRAVITY_M_S2 / self.thrust_accel_m_s2

    @classmethod
    def preset(cls, name: str) -> "ModelParams":
        """Constants of a known vehicle: ``"x500"`` (PX4 Holybro X500) or ``"generic_quad"``."""
        try:
            return PRESETS[name]
        except KeyError:
            raise ValueError(f"unknown vehicle preset {name!r}; known: {sorted(PRESETS)}") from None

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelParams":
        """Inverse of ``to_dict``; unknown keys raise ``ValueError``."""
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown model parameter(s): {sorted(extra)}")
        kw = {}
        for k, v in d.items():
            if isinstance(v, list):
                v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
            kw[k] = v
        return cls(**kw)

    def torque_matrix(self) -> NDArray[np.float64]:
        """(3, 4) map from per-rotor thrust (N) to body torque (N m, FRD)."""
        xy = np.asarray(self.rotor_xy_m, dtype=float)
        spin = np.asarray(self.rotor_spin, dtype=float)
        # roll = -y*T (thrust is along -z), pitch = x*T, yaw = spin*km*T
        return np.vstack((-xy[:, 1], xy[:, 0], spin * self.moment_constant_m))

    def motor_ang_accel_matrix(self) -> NDArray[np.float64]:
        """(3, 4) map from squared normalized outputs u^2 to body angular acceleration (rad/s^2)."""
        k = self.motor_constant_n_per_rad2_s2 * self.max_rotor_speed_rad_s**2
        return self.torque_matrix() * k / np.asarray(self.inertia_kg_m2, dtype=float)[:, None]


PRESETS: dict[str, ModelParams] = {
    # PX4 Gazebo / SIH x500: constants as given in PX4's model files.
    "x500": ModelParams(),
    # A typical 450-size quad (1.5 kg, 0.225 m arm on the diagonal); for vehicles without their own preset.
    "generic_quad": ModelParams(
        vehicle="generic_quad",
        mass_kg=1.5,
        inertia_kg_m2=(0.029, 0.029, 0.055),
        rotor_xy_m=tuple(tuple(r) for r in (QUAD_X_SIGNS_XY * 0.159).tolist()),
        motor_constant_n_per_rad2_s2=5.84e-6,
        moment_constant_m=0.06,
        max_rotor_speed_rad_s=1100.0,
    ),
}


def resolve_rate_model(params: ModelParams, samples: SampleArrays) -> str:
    """The concrete rotational model for these samples (resolves ``"auto"``)."""
    if params.rate_model != "auto":
        return params.rate_model
    if np.isfinite(samples.rate_sp_frd_rad_s).all(axis=1).mean() > 0.9:
        return "setpoint"
    if np.isfinite(samples.motors).all(axis=1).mean() > 0.9:
        return "motors"
    return "hold"


@dataclass(frozen=True)
class Prediction:
    """Predicted next states (batch): arrays shaped like the samples' state fields."""

    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    omega_frd_rad_s: NDArray[np.float64]


class QuadrotorModel:
    """One-step predictor x̂_{t+1} = f(x_t, u_t, dt) (paper eq. 1); see the module docstring.

    Parameters
    ----------
    params : model constants and fitted parameters; ``params.rate_model`` must not be
        ``"auto"`` for ``predict_one`` (resolve it with ``with_rate_model``).
    """

    def __init__(self, params: ModelParams | None = None) -> None:
        self.params = params if params is not None else ModelParams.preset("x500")
        p = self.params
        self._kt = float(p.thrust_accel_m_s2)
        self._drag = (float(p.drag_xy_per_s), float(p.drag_xy_per_s), float(p.drag_z_per_s))
        self._tau = tuple(float(t) for t in p.rate_tau_s)
        self._gain = np.asarray(p.torque_gain, dtype=float)
        self._offset = np.asarray(p.torque_offset_rad_s2, dtype=float)
        self._m_alpha = p.motor_ang_accel_matrix() * self._gain[:, None]
        self._offset_t = tuple(float(v) for v in self._offset)

    def kernel_args(self) -> dict:
        """The model's constants as ``kernel.pack`` takes them (k_T, drag, tau, u^2 -> angular acceleration, offsets, g)."""
        return {"thrust_accel_m_s2": self._kt, "drag_ned_per_s": self._drag, "rate_tau_s": self._tau,
                "motor_ang_accel": self._m_alpha, "ang_accel_offset_rad_s2": self._offset_t, "gravity_m_s2": GRAVITY_M_S2}

    def with_rate_model(self, rate_model: str) -> "QuadrotorModel":
        """A copy of this model with another rotational model."""
        return QuadrotorModel(replace(self.params, rate_model=rate_model))

    # -- batch ------------------------------------------------------------------------
    def predict(self, samples: SampleArrays, dt_s: NDArray[np.float64] | None = None,
                dt_rot_s: NDArray[np.float64] | None = None) -> Prediction:
        """Predict x̂_{i+1} from sample i over ``dt_s[i]`` (default: the next sample's interval).

        ``dt_rot_s[i]`` is the interval over which attitude and rate are propagated
        (default ``dt_s``; see ``SampleArrays.rotation_dt_s``).  Returns arrays of
        length N; the last row (no next sample) is predicted with dt = NaN.
        """
        n = len(samples)
        if dt_s is None:
            dt_s = np.full(n, np.nan)
            dt_s[:-1] = samples.dt_s[1:]
            if dt_rot_s is None:
                dt_rot_s = np.full(n, np.nan)
                dt_rot_s[:-1] = samples.rotation_dt_s()[1:]
        dt = np.asarray(dt_s, dtype=float)
        dtr = dt if dt_rot_s is None else np.asarray(dt_rot_s, dtype=float)
        rate_model = resolve_rate_model(self.params, samples)
        q = samples.q_nb
        v = samples.vel_ned_m_s
        zb = frames.body_z_in_ned(q)
        acc = -self._kt * samples.thrust[:, None] * zb - np.asarray(self._drag) * v
        acc[:, 2] += GRAVITY_M_S2
        d = dt[:, None]
        vel_next = v + acc * d
        pos_next = samples.pos_ned_m + v * d + 0.5 * acc * d * d
        w = samples.omega_frd_rad_s
        dr = dtr[:, None]
        if rate_model == "setpoint":
            sp = np.where(np.isfinite(samples.rate_sp_frd_rad_s), samples.rate_sp_frd_rad_s, w)
            decay = np.exp(-dr / np.asarray(self._tau))
            w_next = sp + (w - sp) * decay
        elif rate_model == "motors":
            u = np.nan_to_num(samples.motors, nan=0.0)
            alpha = (u * u) @ self._m_alpha.T + self._offset
            w_next = w + alpha * dr
        else:
            w_next = w.copy()
        q_next = frames.quat_integrate(q, 0.5 * (w + w_next), dtr)
        return Prediction(pos_next, vel_next, q_next, w_next)

    # -- streaming --------------------------------------------------------------------
    def predict_one(self, sample: Sample, dt_s: float, rate_model: str, dt_rot_s: float | None = None) -> tuple[list[float], list[float], tuple[float, float, float, float], list[float]]:
        """Scalar twin of ``predict`` for one sample (pos, vel, q_nb, omega as float lists).

        ``dt_rot_s``: interval for attitude and rate (default ``dt_s``)."""
        return self.predict_flat(sample.flat(), sample.thrust, dt_s, rate_model, dt_rot_s)

    def predict_flat(self, x: tuple[float, ...], thrust: float, dt_s: float, rate_model: str, dt_rot_s: float | None = None
                     ) -> tuple[list[float], list[float], tuple[float, float, float, float], list[float]]:
        """``predict_one`` on a sample's ``Sample.flat()`` tuple ``x`` and its ``thrust`` (``kernel.predict``,
        the streaming detector's form)."""
        out = np.empty(13)
        kernel.predict(np.asarray(x, dtype=float), float(thrust), float(dt_s), math.nan if dt_rot_s is None else float(dt_rot_s),
                       kernel.RATE_CODES[rate_model], self._kernel_p, out)
        o = out.tolist()
        return o[0:3], o[3:6], (o[6], o[7], o[8], o[9]), o[10:13]

    @property
    def _kernel_p(self) -> NDArray[np.float64]:
        p = self.__dict__.get("_kp")
        if p is None:
            p = kernel.pack(**self.kernel_args(), weights=np.ones(12), square_cap=math.inf, window_samples=1)[0]
            self.__dict__["_kp"] = p
        return p


# -- calibration of the model -------------------------------------------------------
@dataclass(frozen=True)
class ModelFit:
    """Result of ``fit_model_params``: the fitted parameters and fit diagnostics."""

    params: ModelParams
    n_transitions: int
    translational_rms_m_s2: float
    rotational_rms_rad_s2: float
    rate_model: str
    notes: list[str] = field(default_factory=list)


def fit_model_params(
    flights: list[SampleArrays],
    base: ModelParams | None = None,
    rate_model: str = "auto",
    fit_drag: bool = True,
) -> ModelFit:
    """Fit ``k_T``, drag and the rotational parameters to nominal flights by least squares.

    Parameters
    ----------
    flights : nominal flights (validated ``SampleArrays``), airborne segments only.
    base : a-priori constants (default: the x500 preset).
    rate_model : ``"auto"`` or a concrete model; ``"auto"`` picks what the samples support.
    fit_drag : fit the linear drag (else keep ``base``'s).
    """
    base = base if base is not None else ModelParams.preset("x500")
    notes: list[str] = []
    rows_q, rows_thrust, rows_v, rows_a = [], [], [], []
    rows_w, rows_wn, rows_sp, rows_u, rows_dt = [], [], [], [], []
    for f in flights:
        idx = np.flatnonzero(f.transition_mask())
        if idx.size == 0:
            continue
        dt = f.dt_s[idx + 1]
        rows_dt.append(dt)
        rows_q.append(f.q_nb[idx])
        rows_thrust.append(f.thrust[idx])
        rows_v.append(f.vel_ned_m_s[idx])
        rows_a.append((f.vel_ned_m_s[idx + 1] - f.vel_ned_m_s[idx]) / dt[:, None])
        rows_w.append(f.omega_frd_rad_s[idx])
        rows_wn.append(f.omega_frd_rad_s[idx + 1])
        rows_sp.append(f.rate_sp_frd_rad_s[idx])
        rows_u.append(f.motors[idx])
    if not rows_dt:
        raise SampleError("no valid transitions to fit the model on (flights empty or all gaps)")
    dt = np.concatenate(rows_dt)
    q = np.concatenate(rows_q)
    thrust = np.concatenate(rows_thrust)
    v = np.concatenate(rows_v)
    a = np.concatenate(rows_a)
    w = np.concatenate(rows_w)
    wn = np.concatenate(rows_wn)
    sp = np.concatenate(rows_sp)
    u = np.concatenate(rows_u)
    n = dt.size

    # Translation: a - g e_z = -k_T thrust z_b - c_xy v_xy - c_z v_z (linear in k_T, c_xy, c_z).
    zb = frames.body_z_in_ned(q)
    target = a.copy()
    target[:, 2] -= GRAVITY_M_S2
    cols = [(-thrust[:, None] * zb).reshape(-1)]
    if fit_drag:
        vxy = np.zeros_like(v)
        vxy[:, :2] = -v[:, :2]
        vz = np.zeros_like(v)
        vz[:, 2] = -v[:, 2]
        cols += [vxy.reshape(-1), vz.reshape(-1)]
    design = np.stack(cols, axis=1)
    rhs = target.reshape(-1)
    if not fit_drag:
        rhs = rhs + (np.asarray([base.drag_xy_per_s, base.drag_xy_per_s, base.drag_z_per_s]) * v).reshape(-1)
    sol, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    kt = float(sol[0])
    if not (0.2 * base.max_specific_thrust_m_s2 < kt < 5.0 * base.max_specific_thrust_m_s2):
        notes.append(f"fitted thrust gain {kt:.2f} m/s^2 implausible for {base.vehicle}; kept a-priori value")
        kt = base.max_specific_thrust_m_s2
    drag_xy, drag_z = (float(np.clip(sol[1], 0.0, 5.0)), float(np.clip(sol[2], 0.0, 5.0))) if fit_drag else (base.drag_xy_per_s, base.drag_z_per_s)
    trans_rms = float(np.sqrt(np.mean((design @ sol - rhs) ** 2)))

    # Rotation.
    probe = SampleArrays(
        t_s=np.arange(n, dtype=float), pos_ned_m=np.zeros((n, 3)), vel_ned_m_s=v, q_nb=q,
        omega_frd_rad_s=w, thrust=thrust, motors=u, rate_sp_frd_rad_s=sp,
    )
    resolved = resolve_rate_model(replace(base, rate_model=rate_model), probe)
    tau = base.rate_tau_s
    gain, offset = base.torque_gain, base.torque_offset_rad_s2
    rot_rms = float("nan")
    dw = (wn - w) / dt[:, None]
    if resolved == "setpoint":
        ok = np.isfinite(sp).all(axis=1)
        e = (sp - w)[ok]
        y = dw[ok]
        tau_l = []
        res = []
        for ax in range(3):
            denom = float(np.dot(e[:, ax], e[:, ax]))
            k = float(np.dot(e[:, ax], y[:, ax]) / denom) if denom > 0 else 1.0 / tau[ax]
            # 1/tau outside [0.5, 200] 1/s means the setpoint does not drive the rate at this sample rate
            if not (0.5 <= k <= 200.0):
                notes.append(f"rate response axis {ax}: fitted 1/tau={k:.3g} 1/s out of range, clipped")
                k = float(np.clip(k, 0.5, 200.0))
            tau_l.append(1.0 / k)
            res.append(y[:, ax] - k * e[:, ax])
        tau = tuple(tau_l)
        rot_rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2)))
    elif resolved == "motors":
        ok = np.isfinite(u).all(axis=1)
        feat = (u[ok] ** 2) @ base.motor_ang_accel_matrix().T
        y = dw[ok]
        g_l, o_l, res = [], [], []
        for ax in range(3):
            design_r = np.stack((feat[:, ax], np.ones(feat.shape[0])), axis=1)
            (g, o), *_ = np.linalg.lstsq(design_r, y[:, ax], rcond=None)
            g_l.append(float(g))
            o_l.append(float(o))
            res.append(y[:, ax] - design_r @ np.array([g, o]))
        gain, offset = tuple(g_l), tuple(o_l)
        rot_rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2)))
    else:
        rot_rms = float(np.sqrt(np.mean(dw**2)))
    params = replace(
        base, thrust_accel_m_s2=kt, drag_xy_per_s=drag_xy, drag_z_per_s=drag_z, rate_tau_s=tuple(tau),
        torque_gain=tuple(gain), torque_offset_rad_s2=tuple(offset), rate_model=resolved,
    )
    return ModelFit(params, int(n), trans_rms, rot_rms, resolved, notes)
