"""A calibrated vehicle profile: everything calibration learned, saved as JSON.

A profile records the model parameters, the divergence normalization, the window,
the nominal baseline (mu_SD, sigma_SD), alpha, the warning rule, the default rule's
evidence calibration (``evidence.EvidenceModel``), and the setup it was learned on
(sample rate, vehicle, frame type, format version), so it is never applied to another
setup by mistake: ``check_stream`` raises ``ProfileMismatchError`` for a stream of
another rate or vehicle type.

A profile read from disk is validated field by field before use (``ProfileSchema``,
pydantic): types, finiteness, ranges and sizes.  A hostile or damaged profile (a
threshold of 1e308, a NaN persistence, a window of ten million samples, a rate of
0 Hz that would make the monitor request interval -1 and switch the vehicle's streams
off) is refused with a ``ValueError`` naming the field, never applied.  So is a profile that
contradicts itself (rotor lists of two lengths, a gap limit below the sample interval, a
``threshold`` that is not mu_SD + alpha sigma_SD: that field is written for the reader, and
moving the level means editing ``alpha`` and removing it, or recalibrating).
"""

from __future__ import annotations

import json
import re
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from . import __version__
from .alignment.logdata import AUTOPILOTS, autopilot_name
from .consistency import GROUP_DIMS
from .drift import N_RESIDUALS, NORMS, DivergenceNorm, threshold_value
from .errors import ProfileMismatchError
from .evidence import EvidenceModel
from .model import RATE_MODELS, ModelParams

FORMAT_VERSION = 2
"""Version 2 adds the default rule (``rule``, ``evidence``); version 1 profiles (0.1) load as paper-rule profiles."""
READABLE_VERSIONS = (1, 2)
RULES = ("default", "paper")
MAX_PROFILE_BYTES = 4 << 20
"""A profile file larger than this is refused unread."""

# MAVLink MAV_TYPE -> frame name (the multirotor and common types; others map to "other").
MAV_TYPE_FRAMES = {
    1: "fixed_wing", 2: "quadrotor", 3: "coaxial", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
    15: "tricopter", 19: "vtol", 20: "vtol", 21: "vtol", 22: "vtol", 23: "vtol", 24: "vtol",
}


FRAMES = frozenset(MAV_TYPE_FRAMES.values())
_OTHER_FRAME = re.compile(r"other\(MAV_TYPE=\d+\)")


def frame_of(vehicle_type: int | str) -> str:
    """Frame name of a MAV_TYPE number or a frame name."""
    if isinstance(vehicle_type, str):
        return vehicle_type
    return MAV_TYPE_FRAMES.get(int(vehicle_type), f"other(MAV_TYPE={int(vehicle_type)})")


@dataclass(frozen=True)
class VehicleProfile:
    """What calibration learned about one vehicle (see the module docstring).

    Attributes
    ----------
    vehicle : model preset name (``"x500"``, ``"generic_quad"``).
    frame : airframe type the profile applies to (``"quadrotor"``).
    model : fitted ``ModelParams``.
    norm : divergence norm, ``"plain"`` or ``"normalized"``.
    residual_scale : nominal RMS of each of the 12 residuals (their units).
    window_samples, window_s : SD window, in samples and in seconds at ``sample_rate_hz``.
    sample_rate_hz : telemetry state rate the profile was learned at (Hz).
    max_gap_s : an interval longer than this is a gap: the window restarts (s).
    mu_sd, sigma_sd : nominal SD mean and standard deviation.
    alpha : sensitivity of T = mu + alpha sigma.
    min_duration_s, rearm_s : warning persistence and re-arm times (s).
    rate_tolerance : relative sample-rate difference accepted by ``check_stream``.
    clip_sigma : cap of one normalized residual (nominal RMS units), None = no cap.
    calibration : provenance (flights, samples, durations, sources, notes).
    rule : the rule applied when none is asked for: ``"default"`` (needs ``evidence``) or ``"paper"``.
    evidence : the default rule's calibration; None for a paper-only profile.
    autopilot : the autopilot of the calibration flights (``AUTOPILOTS``); None = not known
        (profiles before it, logs that do not say). ``check_stream`` refuses a stream of
        another autopilot: its estimator, streams and noise are not what the profile learned.
    """

    vehicle: str
    model: ModelParams
    norm: str
    residual_scale: tuple[float, ...]
    window_samples: int
    window_s: float
    sample_rate_hz: float
    max_gap_s: float
    mu_sd: float
    sigma_sd: float
    alpha: float = 2.5
    min_duration_s: float = 0.0
    rearm_s: float = 2.0
    frame: str = "quadrotor"
    rate_tolerance: float = 0.25
    clip_sigma: float | None = None
    calibration: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    skydrift_version: str = __version__
    rule: str = "paper"
    evidence: EvidenceModel | None = None
    autopilot: str | None = None

    def __post_init__(self) -> None:
        if self.autopilot is not None and self.autopilot not in AUTOPILOTS:
            raise ValueError(f"profile autopilot must be one of {AUTOPILOTS} or None, got {self.autopilot!r}")
        if self.rule not in RULES:
            raise ValueError(f"profile rule must be one of {RULES}, got {self.rule!r}")
        if self.rule == "default" and self.evidence is None:
            raise ValueError("profile rule 'default' needs the evidence calibration")
        if self.norm not in NORMS:
            raise ValueError(f"profile norm must be one of {NORMS}, got {self.norm!r}")
        if len(self.residual_scale) != N_RESIDUALS:
            raise ValueError(f"profile residual_scale must have {N_RESIDUALS} values")
        if int(self.window_samples) < 1:
            raise ValueError("profile window_samples must be >= 1")
        for name in ("sample_rate_hz", "max_gap_s", "mu_sd", "sigma_sd", "alpha"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"profile {name} is not finite")

    @property
    def threshold(self) -> float:
        """T = mu_SD + alpha sigma_SD (paper eq. 4)."""
        return threshold_value(self.mu_sd, self.sigma_sd, self.alpha)

    def divergence_norm(self) -> DivergenceNorm:
        """The ``DivergenceNorm`` this profile prescribes."""
        return DivergenceNorm(self.norm, tuple(self.residual_scale), math.inf if self.clip_sigma is None else self.clip_sigma)

    @property
    def scorable_rates_hz(self) -> tuple[float, float]:
        """(low, high) state rates (Hz) this profile scores: ``sample_rate_hz`` within ``rate_tolerance``
        (the range ``check_stream`` accepts)."""
        return (self.sample_rate_hz * (1.0 - self.rate_tolerance), self.sample_rate_hz * (1.0 + self.rate_tolerance))

    def with_alpha(self, alpha: float) -> "VehicleProfile":
        """The same profile with the paper rule's threshold at another alpha (T = mu + alpha sigma).

        The default rule's levels (its z-scores' alpha, h, the limit on the excess) were fitted at
        the calibration's alpha and stay as they are: recalibrate to move them."""
        return replace(self, alpha=float(alpha))

    def check_stream(self, sample_rate_hz: float | None = None, vehicle_type: int | str | None = None,
                     autopilot: int | str | None = None) -> None:
        """Raise ``ProfileMismatchError`` if a stream's rate, vehicle type or autopilot (MAV_AUTOPILOT
        number or ``AUTOPILOTS`` name; unknown ones are not judged) does not fit this profile."""
        stream_autopilot = autopilot_name(autopilot)
        if self.autopilot is not None and stream_autopilot is not None and stream_autopilot != self.autopilot:
            raise ProfileMismatchError(
                f"profile was calibrated on {self.autopilot} flights but the stream is from {stream_autopilot}; "
                "calibrate a profile for this vehicle with `skydrift calibrate`"
            )
        if vehicle_type is not None and frame_of(vehicle_type) != self.frame:
            raise ProfileMismatchError(
                f"profile is for a {self.frame} ({self.vehicle}) but the stream is from a {frame_of(vehicle_type)}; "
                "calibrate a profile for this vehicle with `skydrift calibrate`"
            )
        if sample_rate_hz is not None and math.isfinite(sample_rate_hz):
            rel = abs(sample_rate_hz - self.sample_rate_hz) / self.sample_rate_hz
            if rel > self.rate_tolerance:
                raise ProfileMismatchError(
                    f"stream state rate {sample_rate_hz:.1f} Hz differs from the profile's {self.sample_rate_hz:.1f} Hz "
                    f"by {100 * rel:.0f}% (> {100 * self.rate_tolerance:.0f}%): the divergence scales with the interval, "
                    "so recalibrate at this rate or request the profile's rate from the vehicle"
                )

    # -- JSON ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        d["model"] = self.model.to_dict()
        d["residual_scale"] = list(self.residual_scale)
        d["evidence"] = None if self.evidence is None else self.evidence.to_dict()
        d["threshold"] = self.threshold  # for the reader; on load it must agree with mu + alpha sigma
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "VehicleProfile":
        """Inverse of ``to_dict``; raises ``ProfileMismatchError`` for another format version."""
        if not isinstance(d, dict):
            raise ValueError("a profile must be a JSON object")
        version = d.get("format_version")
        if "format_version" not in d:
            raise ValueError("not a skydrift profile (no format_version field; make one with `skydrift calibrate`)")
        if version not in READABLE_VERSIONS:
            raise ProfileMismatchError(f"profile format version {version!r} is not supported (this skydrift reads {READABLE_VERSIONS})")
        d = dict(d)
        written = d.pop("threshold", None)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown profile field(s): {unknown}")
        try:
            # Validated as JSON (JSON types, strict: no "1.5" strings taken for numbers).
            v = ProfileSchema.model_validate_json(json.dumps(d, default=str))
        except (TypeError, ValueError, RecursionError) as exc:
            if isinstance(exc, ValidationError):
                raise ValueError(_describe(exc)) from None
            raise ValueError(f"profile cannot be read as JSON data: {exc}") from None
        if written is not None:
            implied = threshold_value(v.mu_sd, v.sigma_sd, v.alpha)
            if not (isinstance(written, (int, float)) and math.isclose(float(written), implied, rel_tol=1e-9, abs_tol=1e-12)):
                raise ValueError(f"field 'threshold': {written!r} disagrees with mu_sd + alpha sigma_sd = {implied:.6g} "
                                 "(it is written for the reader: to move the level, edit alpha and remove this line, or "
                                 "recalibrate with --alpha)")
        kw = v.model_dump()
        kw["model"] = ModelParams.from_dict(kw["model"])
        kw["residual_scale"] = tuple(kw["residual_scale"])
        kw["evidence"] = None if v.evidence is None else EvidenceModel.from_dict(kw["evidence"])
        kw["format_version"] = FORMAT_VERSION
        if kw["evidence"] is not None:
            for g in kw["evidence"].groups:
                if len(g.scales) != GROUP_DIMS[g.name]:
                    raise ValueError(f"field 'evidence.groups.{g.name}.scales': needs {GROUP_DIMS[g.name]} components, got {len(g.scales)}")
                if g.name == "timing" and kw["evidence"].interval_model is None:
                    raise ValueError("field 'evidence.interval_model': the timing group needs it")
                if g.name == "motor_balance" and kw["evidence"].motor_offset is None:
                    raise ValueError("field 'evidence.motor_offset': the motor_balance group needs it")
        return cls(**kw)

    def save(self, path: str | Path) -> Path:
        """Write the profile as indented JSON; returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return p

    @classmethod
    def load(cls, path: str | Path) -> "VehicleProfile":
        """Read a profile; clear ``ValueError`` / ``ProfileMismatchError`` for bad files."""
        p = Path(path)
        try:
            if p.stat().st_size > MAX_PROFILE_BYTES:
                raise ValueError(f"profile {p} is larger than {MAX_PROFILE_BYTES} bytes: not a profile")
            text = p.read_text()
        except OSError as exc:
            raise ValueError(f"cannot read profile {p}: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"profile {p} is not UTF-8 text: {exc}") from None
        try:
            d = json.loads(text, object_pairs_hook=_no_duplicate_keys)
        except json.JSONDecodeError as exc:
            raise ValueError(f"profile {p} is not valid JSON: {exc}") from None
        except RecursionError:
            raise ValueError(f"profile {p} is nested too deeply to be a profile") from None
        except ValueError as exc:  # a key given twice, an integer of thousands of digits
            raise ValueError(f"profile {p} is not a profile: {exc}") from None
        try:
            return cls.from_dict(d)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ProfileMismatchError):
                raise ProfileMismatchError(f"{p}: {exc}") from None
            raise ValueError(f"profile {p} is invalid: {exc}") from None


# -- validation of profiles read from disk ------------------------------------------------
def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are unique (json keeps the last of a repeated key, silently)."""
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        twice = sorted({k for k, _ in pairs if k in seen or seen.add(k)})
        raise ValueError(f"key(s) given twice: {twice}")
    return d


def _finite(lo: float | None = None, hi: float | None = None, *, gt: float | None = None):
    return Annotated[float, Field(ge=lo, le=hi, gt=gt, allow_inf_nan=False)]


_Pos = _finite(hi=1e12, gt=0.0)
_Any = _finite(-1e12, 1e12)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ModelSchema(_Strict):
    """Ranges of the model parameters (SI units, see ``model.ModelParams``)."""

    vehicle: Annotated[str, Field(min_length=1, max_length=64)]
    mass_kg: _finite(hi=1000.0, gt=0.0)
    inertia_kg_m2: tuple[_finite(hi=1e3, gt=0.0), _finite(hi=1e3, gt=0.0), _finite(hi=1e3, gt=0.0)]
    rotor_xy_m: Annotated[list[tuple[_finite(-20.0, 20.0), _finite(-20.0, 20.0)]], Field(min_length=3, max_length=16)]
    rotor_spin: Annotated[list[_finite(-1.0, 1.0)], Field(min_length=3, max_length=16)]
    motor_constant_n_per_rad2_s2: _finite(hi=1.0, gt=0.0)
    moment_constant_m: _finite(0.0, 10.0)
    max_rotor_speed_rad_s: _finite(hi=1e5, gt=0.0)
    thrust_accel_m_s2: _finite(hi=500.0, gt=0.0)
    drag_xy_per_s: _finite(-10.0, 100.0)
    drag_z_per_s: _finite(-10.0, 100.0)
    rate_tau_s: tuple[_finite(hi=10.0, gt=0.0), _finite(hi=10.0, gt=0.0), _finite(hi=10.0, gt=0.0)]
    torque_gain: tuple[_finite(-1e4, 1e4), _finite(-1e4, 1e4), _finite(-1e4, 1e4)]
    torque_offset_rad_s2: tuple[_finite(-1e5, 1e5), _finite(-1e5, 1e5), _finite(-1e5, 1e5)]
    rate_model: Literal[RATE_MODELS]  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _one_entry_per_rotor(self) -> "ModelSchema":
        if len(self.rotor_xy_m) != len(self.rotor_spin):
            raise ValueError(f"rotor_xy_m has {len(self.rotor_xy_m)} rotors, rotor_spin {len(self.rotor_spin)}: one entry per rotor in both")
        return self


class GroupSchema(_Strict):
    # scales: per component the regime coefficients beta (5), then the scale's floor (profiles before it: none)
    name: Literal[tuple(GROUP_DIMS)]  # type: ignore[valid-type]
    scales: Annotated[list[Annotated[list[_finite(0.0, 1e12)], Field(min_length=5, max_length=6)]], Field(min_length=1, max_length=3)]
    mu: tuple[_Any, _Any]
    sigma: tuple[_Pos, _Pos]

    @model_validator(mode="after")
    def _positive_scales(self) -> "GroupSchema":
        # the residuals are divided by the scale: its calm level (beta[0]) and its floor must be > 0
        # (the regime slopes may be 0), or the group's evidence is infinite or NaN
        for k, c in enumerate(self.scales):
            if c[0] <= 0.0 or (len(c) == 6 and c[5] <= 0.0):
                raise ValueError(f"group {self.name} component {k}: the scale's calm level (first value) and floor "
                                 f"(sixth) must be > 0, got {c}")
        return self


class AlarmSchema(_Strict):
    h: _finite(hi=1e9, gt=0.0)
    target_per_hour: _finite(hi=1e6, gt=0.0)
    expected_per_hour: _finite(0.0, 1e9)
    max_nominal_peak: _finite(0.0, 1e9)
    tail_threshold: _finite(0.0, 1e9)
    tail_scale: _finite(hi=1e9, gt=0.0)
    rate_above_threshold_per_hour: _finite(0.0, 1e12)
    nominal_hours: _finite(hi=1e6, gt=0.0)


class IntervalSchema(_Strict):
    bin_s: _finite(hi=1.0, gt=0.0)
    max_interval_s: _finite(hi=60.0, gt=0.0)
    log_prob: Annotated[list[_finite(-1e3, 0.0)], Field(min_length=1, max_length=100_000)]


class EvidenceSchema(_Strict):
    groups: Annotated[list[GroupSchema], Field(min_length=1, max_length=16)]
    kinematic_scale_m: _finite(hi=1e3, gt=0.0)
    kappa: _finite(hi=100.0, gt=0.0)
    z_cap: _finite(hi=1e4, gt=0.0)
    alarm: AlarmSchema
    phi_max: tuple[_finite(0.0, 1e12), _finite(0.0, 1e12), _finite(0.0, 1e12), _finite(0.0, 1e12)]
    absent: Annotated[list[Literal[tuple(GROUP_DIMS)]], Field(max_length=16)] = []  # type: ignore[valid-type]
    specific_force_fit: Optional[Annotated[list[_finite(-1e4, 1e4)], Field(min_length=7, max_length=7)]] = None
    z_abrupt: Optional[_finite(hi=1e12, gt=0.0)] = None
    interval_model: Optional[IntervalSchema] = None
    motor_offset: Optional[tuple[_finite(-10.0, 10.0), _finite(-10.0, 10.0), _finite(-10.0, 10.0)]] = None
    limit_alarm: Optional[AlarmSchema] = None
    limit_hold_s: Optional[_finite(0.0, 60.0)] = None

    @model_validator(mode="after")
    def _groups_once(self) -> "EvidenceSchema":
        names = [g.name for g in self.groups]
        if len(set(names)) != len(names):
            raise ValueError(f"evidence groups must be named once each, got {names}")
        return self


WINDOW_TOLERANCE = 1e-3
"""Relative disagreement allowed between ``window_s`` and ``window_samples / sample_rate_hz``."""


class ProfileSchema(BaseModel):
    """Types, ranges and sizes of a profile file (see the module docstring).

    Bounds are physical plausibility, not tuning: a window is at most ``10000`` samples
    (200 s at 50 Hz), a state rate between 0.2 and 2000 Hz, every statistic finite.
    """

    model_config = ConfigDict(extra="forbid", strict=True)

    vehicle: Annotated[str, Field(min_length=1, max_length=64)]
    model: ModelSchema
    norm: Literal[NORMS]  # type: ignore[valid-type]
    residual_scale: Annotated[list[_finite(hi=1e6, gt=0.0)], Field(min_length=N_RESIDUALS, max_length=N_RESIDUALS)]
    window_samples: Annotated[int, Field(ge=1, le=10000)]
    window_s: _finite(hi=600.0, gt=0.0)
    sample_rate_hz: _finite(0.2, 2000.0)
    max_gap_s: _finite(hi=600.0, gt=0.0)
    mu_sd: _finite(0.0, 1e6)
    sigma_sd: _finite(0.0, 1e6)
    alpha: _finite(hi=100.0, gt=0.0)
    min_duration_s: _finite(0.0, 600.0) = 0.0
    rearm_s: _finite(0.0, 3600.0) = 2.0
    frame: Annotated[str, Field(min_length=1, max_length=64)] = "quadrotor"
    rate_tolerance: _finite(hi=1.0, gt=0.0) = 0.25
    clip_sigma: Optional[_finite(hi=1e6, gt=0.0)] = None
    calibration: dict[str, Any] = {}
    format_version: Literal[READABLE_VERSIONS]  # type: ignore[valid-type]
    skydrift_version: Annotated[str, Field(max_length=64)] = __version__
    rule: Literal[RULES] = "paper"  # type: ignore[valid-type]
    evidence: Optional[EvidenceSchema] = None
    autopilot: Optional[Literal[AUTOPILOTS]] = None  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _consistent(self) -> "ProfileSchema":
        # the window is stored twice (samples, seconds); calibration writes window_s = window_samples / rate
        implied = self.window_samples / self.sample_rate_hz
        if not math.isclose(self.window_s, implied, rel_tol=WINDOW_TOLERANCE):
            raise ValueError(f"window_s {self.window_s:g} s disagrees with window_samples {self.window_samples} at "
                             f"{self.sample_rate_hz:g} Hz ({implied:g} s)")
        if self.max_gap_s < 1.0 / self.sample_rate_hz:
            raise ValueError(f"max_gap_s {self.max_gap_s:g} s is shorter than the sample interval {1.0 / self.sample_rate_hz:g} s "
                             "of sample_rate_hz: every interval would be a gap")
        if self.frame not in FRAMES and not _OTHER_FRAME.fullmatch(self.frame):
            raise ValueError(f"frame {self.frame!r} is not a frame name ({', '.join(sorted(FRAMES))} or other(MAV_TYPE=N))")
        if self.format_version == 1 and self.rule != "paper":
            raise ValueError("a format-1 profile (0.1) has the paper rule only; the default rule needs format 2 (recalibrate)")
        if self.format_version >= 2 and "rule" not in self.model_fields_set:
            raise ValueError("a format-2 profile names its rule ('default' or 'paper'); only format-1 profiles "
                             "are read as paper-rule profiles")
        return self


def _describe(exc: ValidationError) -> str:
    """One line per bad field: ``field 'model.mass_kg': Input should be greater than 0``."""
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(x) for x in err.get("loc", ()))
        parts.append(f"field '{loc}': {err.get('msg', 'invalid')}")
    more = len(exc.errors()) - 5
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")
