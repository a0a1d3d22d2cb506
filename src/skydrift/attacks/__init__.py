"""Slow degradation attacks for the built-in simulator: IMU bias drift, control-loop timing jitter.

Each attack has an onset time (s, mission/telemetry time) and a schedule, none is active by
default, and they compose: pass a list (or ``combine(a, b)``) to ``skydrift.sim.simulate``.
"""

from __future__ import annotations

from typing import Iterable, Union

from .imu_bias import GYRO_RATE_RAD_S2, ImuBiasDrift
from .timing_jitter import TimingJitter

Attack = Union[ImuBiasDrift, TimingJitter]
ATTACK_TYPES = (ImuBiasDrift, TimingJitter)

__all__ = ["Attack", "ATTACK_TYPES", "GYRO_RATE_RAD_S2", "ImuBiasDrift", "TimingJitter", "as_attack_list", "combine"]


def combine(*attacks: Attack) -> tuple[Attack, ...]:
    """Several attacks applied together (a tuple; ``simulate`` accepts it as ``attack``)."""
    return as_attack_list(attacks)


def as_attack_list(attack: "Attack | Iterable[Attack] | None") -> tuple[Attack, ...]:
    """Normalize None / one attack / several attacks to a tuple; reject anything else."""
    if attack is None:
        return ()
    if isinstance(attack, ATTACK_TYPES):
        return (attack,)
    items = tuple(attack)
    for a in items:
        if not isinstance(a, ATTACK_TYPES):
            raise TypeError(f"not an attack: {a!r} (expected ImuBiasDrift or TimingJitter)")
    return items
