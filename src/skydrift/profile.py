"""A calibrated vehicle profile: everything calibration learned, saved as JSON.

A profile records the model parameters, the divergence normalization, the window,
the nominal baseline (mu_SD, sigma_SD), alpha, the warning rule, and the setup it
was learned on (sample rate, vehicle, frame type, format version), so it is never
applied to another setup by mistake: ``check_stream`` raises
``ProfileMismatchError`` for a stream of another rate or vehicle type.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from . import __version__
from .drift import N_RESIDUALS, NORMS, DivergenceNorm, threshold_value
from .errors import ProfileMismatchError
from .model import ModelParams

FORMAT_VERSION = 1

# MAVLink MAV_TYPE -> frame name (the multirotor and common types; others map to "other").
MAV_TYPE_FRAMES = {
    1: "fixed_wing", 2: "quadrotor", 3: "coaxial", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
    15: "tricopter", 19: "vtol", 20: "vtol", 21: "vtol", 22: "vtol", 23: "vtol", 24: "vtol",
}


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
    min_duration_s: float = 0.5
    rearm_s: float = 2.0
    frame: str = "quadrotor"
    rate_tolerance: float = 0.25
    clip_sigma: float | None = None
    calibration: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    skydrift_version: str = __version__

    def __post_init__(self) -> None:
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

    def with_alpha(self, alpha: float) -> "VehicleProfile":
        """The same profile with another sensitivity alpha."""
        return replace(self, alpha=float(alpha))

    def check_stream(self, sample_rate_hz: float | None = None, vehicle_type: int | str | None = None) -> None:
        """Raise ``ProfileMismatchError`` if a stream's rate or vehicle type does not fit this profile."""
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
        d["threshold"] = self.threshold  # informative; recomputed on load
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "VehicleProfile":
        """Inverse of ``to_dict``; raises ``ProfileMismatchError`` for another format version."""
        if not isinstance(d, dict):
            raise ValueError("a profile must be a JSON object")
        version = d.get("format_version")
        if version != FORMAT_VERSION:
            raise ProfileMismatchError(f"profile format version {version!r} is not supported (this skydrift reads {FORMAT_VERSION})")
        d = dict(d)
        d.pop("threshold", None)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown profile field(s): {unknown}")
        required = ("vehicle", "model", "norm", "residual_scale", "window_samples", "window_s", "sample_rate_hz", "max_gap_s", "mu_sd", "sigma_sd")
        missing = [k for k in required if k not in d]
        if missing:
            raise ValueError(f"profile is missing field(s): {missing}")
        d["model"] = ModelParams.from_dict(d["model"])
        d["residual_scale"] = tuple(float(x) for x in d["residual_scale"])
        d["window_samples"] = int(d["window_samples"])
        return cls(**d)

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
            text = p.read_text()
        except OSError as exc:
            raise ValueError(f"cannot read profile {p}: {exc.strerror or exc}") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"profile {p} is not valid JSON: {exc}") from None
        try:
            return cls.from_dict(d)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ProfileMismatchError):
                raise ProfileMismatchError(f"{p}: {exc}") from None
            raise ValueError(f"profile {p} is invalid: {exc}") from None
