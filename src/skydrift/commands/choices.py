"""The closed sets of values the CLI options take, as enums: typer lists them in ``--help``,
refuses anything else with a usage error (exit 2) and completes them in the shell.

The values are written out here rather than imported from where they are defined
(``sim.missions.SCENARIOS``, the airframe and model presets, ``drift.NORMS``,
``profile.RULES``) so that building the CLI does not import the simulator;
``tests/unit/test_cli_conventions.py`` checks that both lists stay equal.  The attack
names come from the attack registry itself (``attacks.NAMES``), which the commands
import anyway.
"""

from __future__ import annotations

from enum import Enum, StrEnum

from ..attacks import NAMES as ATTACK_NAMES


class Scenario(StrEnum):
    """Built-in simulator missions (``sim.missions.SCENARIOS``)."""

    hover = "hover"
    slow = "slow"
    square = "square"
    aggressive = "aggressive"


class Airframe(StrEnum):
    """Simulated airframe presets (``sim.vehicle.PRESETS``)."""

    x500 = "x500"
    x500_ideal = "x500-ideal"


class ModelPreset(StrEnum):
    """A-priori model constants for calibration (``model.PRESETS``)."""

    x500 = "x500"
    generic_quad = "generic_quad"


class Norm(StrEnum):
    """Divergence norms (``drift.NORMS``)."""

    normalized = "normalized"
    plain = "plain"


class Rule(StrEnum):
    """Decision rules (``profile.RULES``)."""

    default = "default"
    paper = "paper"


# One member per registry name (and "none"): a new attack in the registry is a new choice.
Attack = StrEnum("Attack", [("none", "none")] + [(n.replace("-", "_"), n) for n in ATTACK_NAMES])
Attack.__doc__ = "Attack and fault names of the registry (``attacks.NAMES``), or none."


def complete_attacks(incomplete: str) -> list[str]:
    """Shell completion of ``--attack`` lists like ``imu-bias,jitter``: completes the last name."""
    head, sep, last = incomplete.rpartition(",")
    prefix = head + sep
    return [prefix + a.value for a in Attack if a.value.startswith(last) and (not sep or a.value != "none")]


def values(enum: type[Enum]) -> list[str]:
    """The values of an enum, in order (for help texts)."""
    return [m.value for m in enum]
