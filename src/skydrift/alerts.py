"""Alert policy: how loud a ground-station alert is and what it tells the pilot.

Pure decisions, no I/O: the sinks that send STATUSTEXT or print call these.  The
severity escalates with the evidence, on the MAVLink ``MAV_SEVERITY`` scale
(0 EMERGENCY ... 7 DEBUG, smaller is louder):

* ``NOTICE`` (5) when the evidence rises towards the alarm level (alarm ratio >=
  ``notice_ratio``, before the detector has decided anything),
* ``WARNING`` (4) when the detector raises a warning,
* ``CRITICAL`` (2) when, after the warning, the evidence keeps growing (alarm ratio >=
  ``critical_ratio``).

The *alarm ratio* is the detector's decision statistic over its alarm level
(``Detector.alarm_ratio``; >= 1 where a warning condition holds): SD / T under the paper
rule, the larger of S / h (CUSUM) and the excess over its limit under the default rule.
Callers that give none get SD / T.

What a ground station does with each level matters for the choice: QGroundControl
shows every STATUSTEXT in its message list and toolbar indicator, but pops up a
message only for ERROR (3) or worse and speaks it aloud only for CRITICAL (2) or
worse; MAVProxy prints every level on its console.  So with the defaults the pilot
is *told* only when the drift keeps growing; configure ``warning=Severity.ERROR``
(or ``CRITICAL``) for a pop-up at the first warning.

The pilot text fits STATUSTEXT's 50 characters (ASCII, so 50 bytes) and says what is
inconsistent and what to do, e.g. ``skydrift: IMU/attitude inconsistency - land soon``;
the numbers go into the JSON event (``AlertEvent.to_dict``), never into the text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

STATUSTEXT_MAX_CHARS = 50
"""Length of MAVLink STATUSTEXT.text (char[50]; no terminator needed when full)."""


class Severity(IntEnum):
    """MAVLink ``MAV_SEVERITY`` (smaller is more severe)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def parse_severity(value: str | int | Severity) -> Severity:
    """A ``Severity`` from its name (any case, ``MAV_SEVERITY_`` prefix allowed) or number.

    Raises
    ------
    ValueError
        Unknown name or a number outside 0..7 (the message lists the valid names).
    """
    if isinstance(value, Severity):
        return value
    if isinstance(value, int) or (isinstance(value, str) and value.strip().isdigit()):
        n = int(value)
        if 0 <= n <= 7:
            return Severity(n)
    elif isinstance(value, str):
        name = value.strip().upper().removeprefix("MAV_SEVERITY_")
        if name in Severity.__members__:
            return Severity[name]
    valid = ", ".join(f"{s.name.lower()} ({s.value})" for s in Severity)
    raise ValueError(f"unknown MAVLink severity {value!r}; use one of: {valid}")


# What each divergence group compares, in a pilot's words (short: the text has 50 characters).
GROUP_LABELS: dict[str, str] = {
    "position": "position/GPS",
    "velocity": "velocity/accel",
    "attitude": "IMU/attitude",
    "rate": "gyro/rate",
    "specific_force": "accelerometer",
    "angular_rate": "gyro",
    "kinematics": "pos/velocity",
    "timing": "control timing",
    "motor_balance": "motor/propeller",
}
GENERIC_LABEL = "flight state"
"""Label for a group this table does not know (a newer detector's group)."""


@dataclass(frozen=True)
class SeverityPolicy:
    """Which severity each stage of the evidence gets, and where the stages begin.

    Attributes
    ----------
    notice_ratio : alarm ratio from which a rising drift is announced (NOTICE); > 1 or NaN
        disables the early notice.
    critical_ratio : alarm ratio, after a warning, from which the alert becomes CRITICAL.
    rearm_ratio : alarm ratio under which an episode is over and the next rise is announced
        again (hysteresis against flapping around ``notice_ratio``).
    notice, warning, critical : the severities sent at each stage.
    """

    notice_ratio: float = 0.8
    critical_ratio: float = 2.0
    rearm_ratio: float = 0.6
    notice: Severity = Severity.NOTICE
    warning: Severity = Severity.WARNING
    critical: Severity = Severity.CRITICAL

    def __post_init__(self) -> None:
        for name in ("notice", "warning", "critical"):
            object.__setattr__(self, name, parse_severity(getattr(self, name)))
        if not (math.isfinite(self.critical_ratio) and self.critical_ratio > 1.0):
            raise ValueError(f"critical_ratio must be a finite alarm ratio above 1, got {self.critical_ratio!r}")
        if not (math.isfinite(self.rearm_ratio) and 0.0 <= self.rearm_ratio):
            raise ValueError(f"rearm_ratio must be a finite alarm ratio >= 0, got {self.rearm_ratio!r}")
        if math.isfinite(self.notice_ratio) and not (self.rearm_ratio <= self.notice_ratio):
            raise ValueError(f"rearm_ratio {self.rearm_ratio} must not exceed notice_ratio {self.notice_ratio}")
        if not (self.critical <= self.warning <= self.notice):
            raise ValueError(f"severities must escalate: critical {self.critical.name} <= warning {self.warning.name}"
                             f" <= notice {self.notice.name} (smaller is louder)")


class Stage(IntEnum):
    """How far the evidence has gone in the current episode."""

    QUIET = 0
    RISING = 1
    WARNING = 2
    GROWING = 3


def stage_for(ratio: float, in_warning: bool, policy: SeverityPolicy) -> Stage:
    """The evidence stage from the alarm ratio and the detector's warning state (pure).

    Parameters
    ----------
    ratio : the alarm ratio (NaN while the window fills: QUIET unless in warning).
    in_warning : the detector has raised a warning and SD has not fallen back under T.
    policy : the stages' limits.
    """
    if in_warning:
        return Stage.GROWING if ratio >= policy.critical_ratio else Stage.WARNING
    if math.isfinite(policy.notice_ratio) and policy.notice_ratio <= 1.0 and ratio >= policy.notice_ratio:
        return Stage.RISING
    return Stage.QUIET


def severity_for(stage: Stage, policy: SeverityPolicy) -> Severity | None:
    """The severity of an alert at ``stage`` (None: nothing to send)."""
    return {Stage.RISING: policy.notice, Stage.WARNING: policy.warning, Stage.GROWING: policy.critical}.get(stage)


_ACTIONS = {Stage.RISING: "monitor", Stage.WARNING: "land soon", Stage.GROWING: "land now"}
_NOUNS = {Stage.RISING: "drift rising", Stage.WARNING: "inconsistency", Stage.GROWING: "inconsistency"}


def group_label(group: str | None) -> str:
    """A pilot's name for a divergence group (``GENERIC_LABEL`` when unknown or empty)."""
    return GROUP_LABELS.get(str(group or "").strip().lower(), GENERIC_LABEL)


def pilot_text(group: str | None, stage: Stage = Stage.WARNING, vehicle: int | None = None) -> str:
    """STATUSTEXT text for a pilot: what is inconsistent and what to do, <= 50 ASCII characters.

    ``vehicle``: the system id to name, when one ground station hears of several vehicles
    (``#2 ...``; the ``skydrift`` prefix goes when the id would not fit with it).

    >>> pilot_text("attitude")
    'skydrift: IMU/attitude inconsistency - land soon'
    >>> pilot_text("motor_balance", vehicle=12)
    '#12 motor/propeller inconsistency - land soon'
    """
    stage = Stage(stage)
    what = ("consistency back to normal",) if stage == Stage.QUIET else (
        f"{group_label(group)} {_NOUNS[stage]} - {_ACTIONS[stage]}", f"{_NOUNS[stage]} - {_ACTIONS[stage]}")
    heads = ("skydrift: ",) if vehicle is None else (f"skydrift #{int(vehicle)}: ", f"#{int(vehicle)} ")
    for body in what:  # the label goes last: only a label added later could need that
        for head in heads:
            if len(head + body) <= STATUSTEXT_MAX_CHARS:
                return head + body
    return (heads[-1] + what[-1])[:STATUSTEXT_MAX_CHARS]


@dataclass(frozen=True)
class AlertEvent:
    """One alert to send: severity, pilot text and the numbers behind it.

    Attributes
    ----------
    t_s : when (s, the caller's clock: the status snapshot's or the warning's arrival, Unix).
    stage : the evidence stage that triggered it.
    severity : MAV_SEVERITY to send it with.
    text : the STATUSTEXT text (<= 50 characters).
    group : the divergence group that dominated ("" if unknown).
    sd, threshold : SD_t and T (divergence units; the paper rule's numbers).
    sysid : the vehicle it is about (None if not known here).
    ratio : the alarm ratio the stage was decided on (see the module docstring).
    t_boot_s : the same instant on the vehicle clock (s since boot): its last scored sample's;
        NaN if unknown.
    """

    t_s: float
    stage: Stage
    severity: Severity
    text: str
    group: str
    sd: float
    threshold: float
    sysid: int | None = None
    ratio: float = float("nan")
    t_boot_s: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None) for the event stream."""
        def clean(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {
            "t_s": clean(self.t_s), "sysid": self.sysid, "stage": self.stage.name.lower(),
            "severity": int(self.severity), "severity_name": self.severity.name, "text": self.text,
            "group": self.group, "sd": clean(self.sd), "threshold": clean(self.threshold), "ratio": clean(self.ratio),
            "t_boot_s": clean(self.t_boot_s),
        }


class AlertEscalator:
    """Streaming alert policy for one vehicle: one alert each time the evidence escalates.

    Feed every SD value (``update``); an ``AlertEvent`` comes back when the stage rises
    within an episode (QUIET -> RISING -> WARNING -> GROWING, stages may be skipped),
    never twice for the same stage.  The episode ends when the detector's warning is
    over and the alarm ratio falls under ``rearm_ratio`` (or the window restarts: NaN); the
    next rise is announced again.

    Parameters
    ----------
    policy : the severities and limits.
    sysid : vehicle id copied into the events.
    name_vehicle : put ``sysid`` into the pilot's text (several vehicles on one ground station).
    """

    def __init__(self, policy: SeverityPolicy | None = None, sysid: int | None = None, name_vehicle: bool = False) -> None:
        self.policy = policy or SeverityPolicy()
        self.sysid = sysid
        self.name_vehicle = bool(name_vehicle) and sysid is not None
        self.reset()

    def reset(self) -> None:
        """Start a new episode (nothing announced yet)."""
        self.stage = Stage.QUIET
        self.group = ""

    def update(self, t_s: float, sd: float, threshold: float, in_warning: bool, group: str | None = None,
               ratio: float | None = None, t_boot_s: float = float("nan")) -> AlertEvent | None:
        """Next value of the evidence; returns the alert to send now, or None.

        Parameters
        ----------
        t_s : time of the value (s).
        sd, threshold : SD_t and T (divergence units, T > 0), recorded in the alert.
        in_warning : the detector's warning state now (``detector.in_warning``).
        group : the dominating group now (the warning's ``group``/``dominant``); kept
            from the warning for the later, louder alerts of the same episode.
        ratio : the alarm ratio (``Detector.alarm_ratio``); None: SD / T.
        t_boot_s : the value's instant on the vehicle clock (s since boot), copied into the alert.
        """
        if ratio is None:
            ratio = sd / threshold if threshold > 0 and math.isfinite(sd) else float("nan")
        ratio = float(ratio)
        if not in_warning and not ratio >= self.policy.rearm_ratio:
            self.reset()
            return None
        stage = stage_for(ratio, in_warning, self.policy)
        if stage <= self.stage:
            return None
        if group and (not self.group or (stage >= Stage.WARNING > self.stage)):
            self.group = str(group)
        self.stage = stage
        sev = severity_for(stage, self.policy)
        assert sev is not None  # stage > QUIET here
        text = pilot_text(self.group, stage, self.sysid if self.name_vehicle else None)
        return AlertEvent(t_s=float(t_s), stage=stage, severity=sev, text=text, group=self.group,
                          sd=float(sd), threshold=float(threshold), sysid=self.sysid, ratio=ratio,
                          t_boot_s=float(t_boot_s))


POLICY_STAGES = ("notice", "warning", "critical")
"""Stage names that ``parse_policy`` accepts on the left of ``STAGE=LEVEL``."""


def parse_policy(pairs: list[str] | tuple[str, ...] = (), *, notice_ratio: float | None = None,
                 critical_ratio: float | None = None, base: SeverityPolicy | None = None) -> SeverityPolicy:
    """A ``SeverityPolicy`` from ``STAGE=LEVEL`` texts (``"warning=error"``, comma lists allowed).

    Parameters
    ----------
    pairs : e.g. ``["warning=error", "critical=emergency"]`` or ``["warning=error,notice=info"]``;
        STAGE is one of ``POLICY_STAGES``, LEVEL a MAVLink severity name or number.
    notice_ratio, critical_ratio : alarm-ratio limits of the stages (None: keep ``base``'s).
    base : the policy to start from (default ``SeverityPolicy()``).

    Raises
    ------
    ValueError
        A malformed pair, an unknown stage or severity, or severities that do not escalate.
    """
    fields: dict[str, Any] = {}
    for text in pairs:
        for item in str(text).split(","):
            if not item.strip():
                continue
            stage, sep, level = item.partition("=")
            stage = stage.strip().lower()
            if not sep or stage not in POLICY_STAGES:
                raise ValueError(f"alert severity {item.strip()!r}: expected STAGE=LEVEL with STAGE one of "
                                 f"{', '.join(POLICY_STAGES)} (e.g. warning=error)")
            fields[stage] = parse_severity(level)
    if notice_ratio is not None:
        fields["notice_ratio"] = float(notice_ratio)
    if critical_ratio is not None:
        fields["critical_ratio"] = float(critical_ratio)
    b = base or SeverityPolicy()
    if "notice_ratio" in fields and math.isfinite(fields["notice_ratio"]) and fields["notice_ratio"] < b.rearm_ratio:
        fields["rearm_ratio"] = 0.75 * fields["notice_ratio"]  # keep the hysteresis under the early notice
    return SeverityPolicy(**{**b.__dict__, **fields})
