"""Attacks and faults for the built-in simulator, and the one registry that builds them by name.

Sensor level: IMU accelerometer / gyroscope bias ramps (``ImuBiasDrift``), accelerometer
scale-factor drift (``AccelScaleDrift``), slow GNSS position drift (``GnssDrift``), and a
threshold-aware attacker that shapes its bias to stay under the detector's alarm level
(``StealthyBias``).  Actuator level: motor efficiency loss (``MotorEfficiencyLoss``) and
propeller damage (``PropDamage``).  Control-loop timing jitter (``TimingJitter``).

Each has an onset time (s, mission/telemetry time), a schedule and magnitude, is inactive
by default until onset, and they compose: pass a list (or ``combine(a, b)``) to
``skydrift.sim.simulate``.  ``build(name, **params)`` makes one by its command-line name
(``NAMES``); ``simulate``, ``demo`` and ``evaluate`` all go through it.
"""

from __future__ import annotations

from typing import Iterable

from .accel_scale import AccelScaleDrift
from .base import Fault
from .gnss import GnssDrift
from .imu_bias import GYRO_RATE_RAD_S2, ImuBiasDrift
from .motor import MotorEfficiencyLoss, PropDamage
from .stealthy import StealthyBias, StealthyRuntime
from .timing_jitter import TimingJitter

Attack = Fault
ATTACK_TYPES = (ImuBiasDrift, TimingJitter, AccelScaleDrift, MotorEfficiencyLoss, PropDamage, GnssDrift, StealthyBias)

_BUILDERS = {
    "imu-bias": (ImuBiasDrift, {}),
    "gyro-bias": (ImuBiasDrift, {"accel_rate_m_s3": (0.0, 0.0, 0.0), "gyro_rate_rad_s2": (GYRO_RATE_RAD_S2, 0.0, 0.0)}),
    "accel-scale": (AccelScaleDrift, {}),
    "jitter": (TimingJitter, {}),
    "motor-loss": (MotorEfficiencyLoss, {}),
    "prop-damage": (PropDamage, {}),
    "gnss-drift": (GnssDrift, {}),
    "stealthy": (StealthyBias, {}),
}
NAMES: tuple[str, ...] = tuple(_BUILDERS)
"""Attack and fault names accepted by ``build`` and ``skydrift simulate --attack``."""

__all__ = [
    "ATTACK_TYPES", "AccelScaleDrift", "Attack", "Fault", "GYRO_RATE_RAD_S2", "GnssDrift", "ImuBiasDrift",
    "MotorEfficiencyLoss", "NAMES", "PropDamage", "StealthyBias", "StealthyRuntime", "TimingJitter", "as_attack_list",
    "attack_class", "build", "combine",
]


def attack_class(name: str) -> type:
    """The class behind a name of ``NAMES``."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown attack {name!r} (known: {', '.join(NAMES)})")
    return _BUILDERS[name][0]


def build(name: str, **params) -> Fault:
    """The attack/fault ``name`` (one of ``NAMES``) with its defaults overridden by ``params``.

    ``gyro-bias`` is ``ImuBiasDrift`` with the accelerometer ramp off and the gyroscope ramp
    ``GYRO_RATE_RAD_S2`` about x; ``stealthy`` needs ``profile=PATH``.  Unknown names and
    parameters raise ``ValueError``.
    """
    cls = attack_class(name)
    defaults = dict(_BUILDERS[name][1])
    known = set(cls.__dataclass_fields__)
    bad = sorted(set(params) - known)
    if bad:
        raise ValueError(f"attack {name!r} has no parameter {bad[0]!r} (parameters: {', '.join(sorted(known))})")
    defaults.update(params)
    try:
        return cls(**defaults)
    except TypeError as exc:
        raise ValueError(f"attack {name!r}: {exc}") from exc


def combine(*attacks: Fault) -> tuple[Fault, ...]:
    """Several attacks applied together (a tuple; ``simulate`` accepts it as ``attack``)."""
    return as_attack_list(attacks)


def as_attack_list(attack: "Fault | Iterable[Fault] | None") -> tuple[Fault, ...]:
    """Normalize None / one attack / several attacks to a tuple; reject anything else."""
    if attack is None:
        return ()
    if isinstance(attack, Fault):
        return (attack,)
    items = tuple(attack)
    for a in items:
        if not isinstance(a, Fault):
            raise TypeError(f"not an attack: {a!r} (expected one of {', '.join(c.__name__ for c in ATTACK_TYPES)})")
    return items
