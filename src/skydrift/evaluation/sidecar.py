"""The run sidecar (``<run>.json`` next to a recorded log): the fields ``evaluate --logs`` reads.

A sidecar describes one recorded run: its scenario, the attack and its ramp, the event
times (``t_on`` …) and the ground-truth threshold crossings (the PX4 SITL set's README
documents the format).  Only the fields read here are checked; every other field is kept
as it is.  A field of the wrong type (``"attack": ["imu_bias_drift"]``, ``"times": [1, 2]``,
``"rate_per_s": "fast"``) makes the sidecar invalid: the run is skipped with the field named,
instead of failing the evaluation halfway or scoring it with a silent gap.

Units: ``unix_s`` seconds (UNIX, the tlog's packet clock), ``tlog_rel_s`` seconds since the
first tlog packet, ``*_ulog_us`` microseconds of the PX4 clock, ``*_rel_t_on_s`` seconds
after ``t_on`` (PX4 clock), ``rate_per_s`` the bias ramp (m/s^2 or rad/s per second).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, StrictStr, ValidationError

__all__ = ["ValidationError", "validate_sidecar", "sidecar_error", "attack_label", "attack_label_beside"]

NOT_ATTACKED = (None, "none")
"""``attack`` values of a nominal run."""
LOG_SUFFIXES = (".tlog.xz", ".ulg.xz", ".bin.xz", ".tlog", ".ulg", ".bin")
"""Log file endings a sidecar ``<run>.json`` sits beside (longest first)."""


class _Fields(BaseModel):
    """A sidecar part: the fields below are typed, any other is kept."""

    model_config = ConfigDict(extra="allow")


class EventTime(_Fields):
    unix_s: float | None = None
    tlog_rel_s: float | None = None
    ulog_us: float | None = None


class Crossing(_Fields):
    """First sample above a ground-truth threshold, and the first start of a 1 s stretch above it."""

    first_ulog_us: float | None = None
    first_rel_t_on_s: float | None = None
    sustained1s_ulog_us: float | None = None
    sustained1s_rel_t_on_s: float | None = None


class Threshold(_Fields):
    since_t_on: Crossing | None = None


class GroundTruthSummary(_Fields):
    thresholds: dict[str, Threshold] = Field(default_factory=dict)


class AttackParams(_Fields):
    param: StrictStr | None = None
    rate_per_s: float | None = None
    duty_start: float | None = None
    duty_end: float | None = None
    ramp_s: float | None = None


class Px4Build(_Fields):
    board: StrictStr | None = None


class Sidecar(_Fields):
    scenario: StrictStr
    attack: StrictStr | None
    px4: Px4Build | None = None
    times: dict[str, EventTime | None] | None = None
    attack_params: AttackParams | None = None
    ground_truth_summary: GroundTruthSummary | None = None


def validate_sidecar(meta: Any) -> dict[str, Any]:
    """``meta`` checked against the sidecar fields; returns it as a plain dict (``ValidationError`` if not)."""
    return Sidecar.model_validate(meta).model_dump(exclude_unset=True)


def sidecar_error(exc: ValidationError) -> str:
    """A one-line reason: the first wrong field and what was wrong with it (and how many more)."""
    errs = exc.errors()
    first = errs[0]
    where = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"field {where}: {first['msg']}{more}"


def attack_label(meta: dict[str, Any]) -> str | None:
    """The run's attack (or fault) label, None for a nominal run: the one rule that keeps a
    labelled run out of every calibration."""
    a = meta.get("attack")
    return None if a in NOT_ATTACKED else str(a)


def attack_label_beside(log_path: str | Path) -> tuple[str, Path] | None:
    """(label, sidecar path) when a run sidecar beside ``log_path`` labels it an attack run, else
    None (no sidecar, not a run's, unreadable: nothing is known of the flight)."""
    p = Path(log_path)
    name = p.name
    stem = next((name[: -len(s)] for s in LOG_SUFFIXES if name.lower().endswith(s)), p.stem)
    js = p.with_name(stem + ".json")
    try:
        meta = json.loads(js.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or "scenario" not in meta or "attack" not in meta:
        return None
    label = attack_label(meta)
    return None if label is None else (label, js)
