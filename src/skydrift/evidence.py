"""Per-group stability drift and its combination without dilution (the default rule).

For every scored group g (``consistency.DEFAULT_GROUPS``), its residual r_g (d_g
components) is divided by its regime-conditioned nominal RMS (``regime``), u_g, and
two windowed statistics are kept over the last k transitions of the segment:

* energy  ``E_g = mean_k(|u_g|^2) / d_g``  — the paper's windowed divergence, per group
  (about 1 in nominal flight): noise, vibration, timing irregularity;
* shift   ``B_g = k |mean_k(u_g)|^2 / d_g`` — a persistent offset (a sensor bias) that
  averages out of nothing: it grows with k times the squared offset.  Scored only in
  the sensor groups (``SHIFT_GROUPS``), where an offset is the physical signature of
  a bias; in the state-residual groups persistent offsets are the estimator's own
  corrections (heading alignment in turns, GNSS fusion), so those are judged by
  their energy, as the paper judges its divergence.

Each statistic becomes a z-score against its nominal mean and standard deviation
(``z = (x - mu) / sigma``, so z > alpha is the paper's SD > mu + alpha sigma), and the
drift excess is the largest z over the deciding groups and both statistics (the
``REPORT_ONLY_GROUPS`` are shown, not decided on): one group diverging is enough; quiet groups cannot dilute it (as they do in a norm over all
residuals).  ``GroupStatistics`` is the fitted description; ``evidence_batch`` the
batch computation.

The same equations exist twice on purpose, in two forms: ``kernel`` computes them one
transition at a time (compiled; the detector's streaming and batch faces both run it),
``evidence_batch`` column by column in numpy over a whole flight (calibration scores its
cross-validation folds with it, on residuals it has already computed).  Each is the other's
independent check: ``tests/unit/core/test_kernel.py`` holds them equal number for number, so
a change to one that is not made to the other fails there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .consistency import GROUP_DIMS, GroupResiduals, SpecificForceFit
from .drift import rolling_mean_segments
from .regime import RegimeScale, fit_regime_scale
from .sequential import LIMIT_HOLD_S, AlarmLevel
from .timing import IntervalModel

Array = NDArray[np.float64]

STATS = ("energy", "shift")
SHIFT_GROUPS = ("specific_force", "angular_rate", "motor_balance")
"""Groups whose shift statistic is scored (see the module docstring)."""
REPORT_ONLY_GROUPS = ("kinematics", "velocity")
"""Groups computed and reported but not part of the decision.  The estimator's position
against its own velocity breaks only through the estimator's corrections (GNSS fusion,
resets), which are not flight dynamics and not attack evidence (PX4 SITL: nominal
hovers show 5 s stretches of GNSS correction with kinematic energy 3-8 sigma); the
velocity residual carries the same corrections (the estimator's velocity is pulled
by each GNSS fusion: on PX4 SITL nominal hovers its energy reached 10 sigma against a
calibration without aggressive flights).  Both are shown in every report; the attacks
are decided by the groups whose streams they corrupt (specific force, angular rate)
and by the rotational dynamics (attitude, rate)."""
Z_CAP = 10.0
"""The drift excess counts at most this much (sigma-equivalents) per second in the CUSUM:
a single short burst (one GNSS step, one odd window) cannot reach the alarm level on
its own; a slow attack keeps the excess up and does."""
ABRUPT_MARGIN = 2.0
"""An excess above this factor times the largest one seen in the (cross-validated) nominal
flights — never below twice ``Z_CAP`` — is unprecedented: it counts in full, uncapped, so
an abrupt fault (a motor failing) warns within a fraction of a second."""


EVIDENCE_BLOCK = 16384
"""Rows per block of ``evidence_batch``'s elementwise stage."""


@dataclass(frozen=True)
class GroupStatistics:
    """What calibration learned about one group.

    Attributes
    ----------
    name : group name.
    scales : regime-conditioned nominal mean square, one per component (a bias shows
        along one axis; a pooled scale would let the noisiest axis hide it).
    mu, sigma : nominal mean and standard deviation of (energy, shift).
    """

    name: str
    scales: tuple[RegimeScale, ...]
    mu: tuple[float, float]
    sigma: tuple[float, float]

    @property
    def dim(self) -> int:
        """Residual components of the group."""
        return GROUP_DIMS[self.name]


def normalized(residual: Array, scales: tuple[RegimeScale, ...], phi: Array) -> Array:
    """u = r / sqrt(nominal mean square at the regime), per component (N, d)."""
    ms = np.column_stack([sc.mean_square(phi) for sc in scales])
    return residual / np.sqrt(ms)


def window_statistics(u: Array, valid: NDArray[np.bool_], segment: NDArray[np.int64], k: int) -> tuple[Array, Array]:
    """Energy and shift (N,) of normalized residuals ``u`` (N, d) over windows of ``k``."""
    d = u.shape[1]
    stacked = rolling_mean_segments(np.column_stack((np.sum(u * u, axis=1), u)), valid, segment, k)
    energy = stacked[:, 0] / d
    shift = k * np.sum(stacked[:, 1:] ** 2, axis=1) / d
    return energy, shift


def zscores(energy: Array, shift: Array, stats: GroupStatistics) -> Array:
    """(N, 2) z-scores of (energy, shift); the shift's is -inf outside ``SHIFT_GROUPS``."""
    zs = (shift - stats.mu[1]) / stats.sigma[1] if stats.name in SHIFT_GROUPS else np.full(len(shift), -np.inf)
    return np.column_stack(((energy - stats.mu[0]) / stats.sigma[0], np.where(np.isnan(shift), np.nan, zs)))


@dataclass(frozen=True)
class EvidenceModel:
    """Everything the default rule learned in calibration (saved in the profile).

    Attributes
    ----------
    groups : the scored groups' statistics, in order.
    kinematic_scale_m : nominal RMS of the kinematic residual (m), for recognising
        estimator corrections.
    kappa : CUSUM allowance (sigma-equivalents; the paper's alpha).
    z_cap : largest excess one sample contributes (``Z_CAP``).
    alarm : the CUSUM alarm level and its false-alarm rate.
    phi_max : largest regime feature values calibration saw (``regime.FEATURES``).
    absent : groups the calibration flights had no streams for.
    specific_force_fit : the accelerometer model (``consistency.SpecificForceFit``), None
        when the calibration flights had no accelerometer.
    z_abrupt : above this excess the cap is lifted (``ABRUPT_MARGIN``); inf = never.
    interval_model : the nominal interval distribution of the ``timing`` group; None when
        it was not calibrated (profiles before it, flights without a vehicle clock).
    motor_offset : nominal mean motor torque fraction of the ``motor_balance`` group; None
        when it was not calibrated (no motor outputs).
    limit_alarm : the limit on the excess (``sequential``: the combined Shewhart-CUSUM
        scheme) and its false-alarm rate; its ``h`` is the limit's height above ``kappa``.
        None = no limit (profiles before it).
    limit_hold_s : how long the excess must stay above the limit (s).
    """

    groups: tuple[GroupStatistics, ...]
    kinematic_scale_m: float
    kappa: float
    z_cap: float
    alarm: AlarmLevel
    phi_max: tuple[float, ...]
    absent: tuple[str, ...] = field(default_factory=tuple)
    specific_force_fit: SpecificForceFit | None = None
    z_abrupt: float = math.inf
    interval_model: IntervalModel | None = None
    motor_offset: tuple[float, float, float] | None = None
    limit_alarm: AlarmLevel | None = None
    limit_hold_s: float = LIMIT_HOLD_S

    @property
    def z_limit(self) -> float:
        """The limit on the drift excess (sigma-equivalents): ``kappa`` + the limit's alarm
        level; inf when the profile has none (profiles before it: the CUSUM alone decides)."""
        return math.inf if self.limit_alarm is None else self.kappa + self.limit_alarm.h

    @property
    def group_names(self) -> tuple[str, ...]:
        """Names of the scored groups."""
        return tuple(g.name for g in self.groups)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "groups": [{"name": g.name, "scales": [sc.to_list() for sc in g.scales], "mu": list(g.mu), "sigma": list(g.sigma)}
                       for g in self.groups],
            "kinematic_scale_m": self.kinematic_scale_m,
            "kappa": self.kappa,
            "z_cap": self.z_cap,
            "alarm": dict(self.alarm.__dict__),
            "phi_max": list(self.phi_max),
            "absent": list(self.absent),
            "specific_force_fit": None if self.specific_force_fit is None else list(self.specific_force_fit.coef),
            "z_abrupt": self.z_abrupt if math.isfinite(self.z_abrupt) else None,
            "interval_model": None if self.interval_model is None else self.interval_model.to_dict(),
            "motor_offset": None if self.motor_offset is None else list(self.motor_offset),
            "limit_alarm": None if self.limit_alarm is None else dict(self.limit_alarm.__dict__),
            "limit_hold_s": self.limit_hold_s,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvidenceModel":
        """Inverse of ``to_dict`` (the profile validates the values first)."""
        groups = tuple(
            GroupStatistics(name=str(g["name"]), scales=tuple(RegimeScale.from_list(sc) for sc in g["scales"]),
                            mu=(float(g["mu"][0]), float(g["mu"][1])), sigma=(float(g["sigma"][0]), float(g["sigma"][1])))
            for g in d["groups"]
        )
        return cls(groups=groups, kinematic_scale_m=float(d["kinematic_scale_m"]), kappa=float(d["kappa"]),
                   z_cap=float(d["z_cap"]), alarm=AlarmLevel(**{k: float(v) for k, v in d["alarm"].items()}),
                   phi_max=tuple(float(x) for x in d["phi_max"]), absent=tuple(str(x) for x in d.get("absent", ())),
                   specific_force_fit=None if d.get("specific_force_fit") is None
                   else SpecificForceFit(tuple(float(c) for c in d["specific_force_fit"])),
                   z_abrupt=math.inf if d.get("z_abrupt") is None else float(d["z_abrupt"]),
                   interval_model=None if d.get("interval_model") is None else IntervalModel.from_dict(d["interval_model"]),
                   motor_offset=None if d.get("motor_offset") is None
                   else (float(d["motor_offset"][0]), float(d["motor_offset"][1]), float(d["motor_offset"][2])),
                   limit_alarm=None if d.get("limit_alarm") is None
                   else AlarmLevel(**{k: float(v) for k, v in d["limit_alarm"].items()}),
                   limit_hold_s=LIMIT_HOLD_S if d.get("limit_hold_s") is None else float(d["limit_hold_s"]))


@dataclass
class EvidenceTrace:
    """The default rule's quantities over a flight (batch), one row per sample.

    Attributes
    ----------
    groups : scored group names (present in the flight and calibrated).
    z : (N, G, 2) z-scores of (energy, shift) per group.
    group_z : (N, G) the larger of the two per group.
    excess : (N,) drift excess Z_t = max over the deciding groups, capped at ``z_cap`` unless it
        exceeds ``z_abrupt`` (NaN while windows fill).
    raw_excess : (N,) the same, never capped.
    absent : calibrated groups whose streams this flight lacks.
    """

    groups: tuple[str, ...]
    z: Array
    group_z: Array
    excess: Array
    absent: tuple[str, ...]
    raw_excess: Array | None = None


def evidence_batch(model: EvidenceModel, gr: GroupResiduals, phi: Array, segment: NDArray[np.int64], k: int) -> EvidenceTrace:
    """z-scores and drift excess of every calibrated group present in the flight."""
    names, stats, absent = [], [], []
    for st in model.groups:
        if not gr.present.get(st.name, False):
            absent.append(st.name)
            continue
        names.append(st.name)
        stats.append(st)
    n = len(gr.valid)
    # Every group's window columns (|u|^2, then u: as ``window_statistics``) side by side, so
    # that one ``rolling_mean_segments`` pass serves all groups; columns are independent, so
    # the numbers are those of one pass per group.
    phi = np.asfortranarray(phi, dtype=float)  # contiguous feature columns for ``mean_square``
    phi_finite = tuple(bool(f) for f in np.isfinite(phi).all(axis=0))
    cols = np.empty((n, sum(1 + st.dim for st in stats)), order="F")  # column-major: contiguous running sums
    # in blocks of rows, so that the temporaries stay in cache (elementwise: same numbers)
    for b0 in range(0, n, EVIDENCE_BLOCK):
        b1 = min(n, b0 + EVIDENCE_BLOCK)
        ph = phi[b0:b1]
        c = 0
        for st in stats:
            r = gr.residuals[st.name]
            d = st.dim
            for i, sc in enumerate(st.scales):
                np.divide(r[b0:b1, i], np.sqrt(sc.mean_square(ph, phi_finite)), out=cols[b0:b1, c + 1 + i])
            u2 = cols[b0:b1, c + 1:c + 1 + d] ** 2
            cols[b0:b1, c] = u2[:, 0]
            for i in range(1, d):
                cols[b0:b1, c] += u2[:, i]
            c += 1 + d
    stacked = rolling_mean_segments(cols, gr.valid, segment, k, overwrite_values=True) if stats else cols
    zs = []
    c = 0
    for st in stats:
        d = st.dim
        m2 = stacked[:, c + 1:c + 1 + d] ** 2
        sh = m2[:, 0].copy()
        for i in range(1, d):
            sh += m2[:, i]
        zs.append(zscores(stacked[:, c] / d, k * sh / d, st))
        c += 1 + d
    decide = [j for j, g in enumerate(names) if g not in REPORT_ONLY_GROUPS]
    if zs and decide:
        z = np.stack(zs, axis=1)
        # pairwise np.maximum instead of np.max over tiny axes: the same values (NaN propagates alike), faster
        group_z = np.maximum(z[:, :, 0], z[:, :, 1])
        raw = group_z[:, decide[0]].copy()
        for j in decide[1:]:
            np.maximum(raw, group_z[:, j], out=raw)
        with np.errstate(invalid="ignore"):
            excess = np.where(raw > model.z_abrupt, raw, np.minimum(raw, model.z_cap))
    else:
        z, group_z, excess = np.zeros((n, 0, 2)), np.zeros((n, 0)), np.full(n, np.nan)
        raw = excess
    return EvidenceTrace(groups=tuple(names), z=z, group_z=group_z, excess=excess, absent=tuple(absent), raw_excess=raw)


def fit_group_statistics(name: str, residual_sets: list[Array], phi_sets: list[Array], valid_sets: list[NDArray[np.bool_]],
                         segment_sets: list[NDArray[np.int64]], k: int, alpha: float, conditioned: bool = True,
                         single_sample_max: float | None = None) -> GroupStatistics:
    """Learn one group's scales and (energy, shift) reference from nominal flights.

    The reference of each statistic is robust: ``mu`` is its nominal median and
    ``sigma`` is chosen so that ``mu + alpha sigma`` is its nominal quantile at
    ``Phi(alpha)`` (the probability a Gaussian puts below mu + alpha sigma: 99.38 %
    for alpha = 2.5).  The windowed statistics are skewed and heavy-tailed, so a
    mean and standard deviation would misplace the paper's threshold.

    ``single_sample_max`` is the largest squared residual one transition can have (the
    ``timing`` group's ``IntervalModel.max_surprise``): the energy's sigma is then at least
    what one such transition adds to the window, so that one odd sample moves the z-score
    by at most one.  Without it a stream that is nearly deterministic in nominal flight
    (PX4 lockstep SITL stamps only 16 and 24 ms intervals) would turn a single odd
    interval into a many-sigma excess.
    """
    d = GROUP_DIMS[name]
    ph = np.concatenate([p[v] for p, v in zip(phi_sets, valid_sets)])
    scales = []
    for c in range(d):
        sq = np.concatenate([r[v, c] ** 2 for r, v in zip(residual_sets, valid_sets)])
        scales.append(fit_regime_scale(sq, ph, conditioned))
    scales_t = tuple(scales)
    es, bs = [], []
    for r, p, v, sg in zip(residual_sets, phi_sets, valid_sets, segment_sets):
        e, b = window_statistics(normalized(r, scales_t, p), v, sg, k)
        es.append(e)
        bs.append(b)
    e = np.concatenate(es)
    b = np.concatenate(bs)
    e, b = e[np.isfinite(e)], b[np.isfinite(b)]
    if e.size < 2:
        raise ValueError(f"group {name}: no full window in the nominal flights")
    q = 0.5 * (1.0 + math.erf(alpha / math.sqrt(2.0)))  # Phi(alpha)
    mu, sigma = [], []
    floors = [0.0, 0.0]
    if single_sample_max is not None:
        floors[0] = float(single_sample_max) / (k * d * min(sc.beta[0] for sc in scales_t))
    for x, floor in zip((e, b), floors):
        m = float(np.median(x))
        spread = (float(np.quantile(x, q)) - m) / alpha
        mu.append(m)
        sigma.append(max(spread, floor, 1e-9 * max(abs(m), 1.0)))
    return GroupStatistics(name=name, scales=scales_t, mu=(mu[0], mu[1]), sigma=(sigma[0], sigma[1]))


