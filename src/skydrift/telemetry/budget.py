"""Link budget: which stream rate the requested MAVLink messages can have on a link of given capacity.

A telemetry radio at 57600 baud carries about 5.7 kB/s (8N1 framing: 10 bits on the
wire per byte), and the autopilot needs part of it for its own traffic; the monitor's
default request of the aligner's streams at 50 Hz is more than that.  This module
computes the bytes each requested message takes on the wire — payload length from
pymavlink's message definitions (all fields, extensions included: MAVLink 2 may cut
trailing zero bytes, so this is the worst case) plus the MAVLink 2 frame (10-byte
header, 2-byte CRC, 13-byte signature when signed) — and picks the highest request
rate that fits a budget in bytes per second.

Whether the chosen rate can be *scored* is the profile's word (a profile is
calibrated at one state rate and accepts it within a tolerance): ``plan_rate`` takes
that range and says when the link is too slow for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..errors import TelemetryError

MAVLINK2_HEADER_BYTES = int(mavlink2.HEADER_LEN_V2)
"""STX, length, incompat and compat flags, sequence, sysid, compid, 3-byte message id."""
MAVLINK2_CRC_BYTES = 2
MAVLINK2_SIGNATURE_BYTES = int(mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN)
SERIAL_BITS_PER_BYTE = 10
"""8N1 framing: start bit, 8 data bits, stop bit."""
SERIAL_SHARE = 0.8
"""Share of a serial link's capacity the requested streams may take by default (the rest is
left to the autopilot's own messages: heartbeat, status, parameters, mission, STATUSTEXT)."""


def message_wire_bytes(name: str, signed: bool = False) -> int:
    """Bytes one MAVLink 2 message ``name`` takes on the wire at most (payload + frame).

    Raises
    ------
    TelemetryError
        Unknown message name.
    """
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{str(name).upper()}", None)
    if mid is None or mid not in mavlink2.mavlink_map:
        raise TelemetryError(f"unknown MAVLink message name {name!r}")
    payload = mavlink2.mavlink_map[mid].unpacker.size
    return payload + MAVLINK2_HEADER_BYTES + MAVLINK2_CRC_BYTES + (MAVLINK2_SIGNATURE_BYTES if signed else 0)


def serial_budget_bytes_s(baud: int, share: float = SERIAL_SHARE) -> float:
    """Bytes per second the requested streams may use on a serial link of ``baud`` bit/s."""
    if not (baud > 0):
        raise TelemetryError(f"bad baud rate {baud!r}")
    return share * float(baud) / SERIAL_BITS_PER_BYTE


@dataclass(frozen=True)
class RatePlan:
    """The stream rate chosen for a link budget.

    Attributes
    ----------
    rate_hz : the rate to request for every stream (Hz).
    wanted_hz : the rate asked for (the profile's sample rate or ``--rate-hz``).
    bytes_per_s : what the streams take at ``rate_hz`` (bytes/s, worst case).
    budget_bytes_s : the budget (bytes/s); inf when none was given.
    bytes_per_round : bytes of one message of each stream (one "round").
    scorable_hz : (low, high) state rates the profile can score (Hz).
    lowered : ``rate_hz`` is below ``wanted_hz`` to fit the budget.
    scorable : ``rate_hz`` lies within ``scorable_hz``.
    """

    rate_hz: float
    wanted_hz: float
    bytes_per_s: float
    budget_bytes_s: float
    bytes_per_round: int
    scorable_hz: tuple[float, float]
    lowered: bool
    scorable: bool

    def describe(self) -> str:
        """One line for the console."""
        budget = "no budget" if math.isinf(self.budget_bytes_s) else f"budget {self.budget_bytes_s:.0f} B/s"
        text = f"streams at {self.rate_hz:.3g} Hz take {self.bytes_per_s:.0f} B/s ({budget})"
        if self.lowered:
            text += f", lowered from {self.wanted_hz:g} Hz to fit"
        return text

    def problem(self) -> str | None:
        """Why the profile cannot score the planned rate (None if it can)."""
        if self.scorable:
            return None
        lo, hi = self.scorable_hz
        return (f"the link budget allows {self.rate_hz:.3g} Hz, but the profile can score only state rates of "
                f"{lo:.3g}..{hi:.3g} Hz: this vehicle will NOT be scored. Raise --link-budget / the baud rate, "
                f"request fewer streams, or calibrate a profile at {self.rate_hz:.3g} Hz")


def plan_rate(names: Iterable[str], wanted_hz: float, budget_bytes_s: float | None,
              scorable_hz: tuple[float, float], signed: bool = False) -> RatePlan:
    """The highest rate <= ``wanted_hz`` at which one message of each stream per period fits the budget.

    Parameters
    ----------
    names : MAVLink message names requested at the same rate (unknown names are an error).
    wanted_hz : the rate asked for (Hz, > 0).
    budget_bytes_s : bytes per second the streams may take; None: no limit.
    scorable_hz : (low, high) state rates the profile can score (Hz).
    signed : the frames carry a MAVLink 2 signature.
    """
    per_round = sum(message_wire_bytes(n, signed) for n in names)
    budget = math.inf if budget_bytes_s is None else float(budget_bytes_s)
    if not (budget > 0):
        raise TelemetryError(f"link budget must be > 0 bytes/s, got {budget_bytes_s!r}")
    rate = float(wanted_hz)
    lowered = False
    if per_round > 0 and rate * per_round > budget:
        rate = budget / per_round
        lowered = True
    lo, hi = scorable_hz
    return RatePlan(rate_hz=rate, wanted_hz=float(wanted_hz), bytes_per_s=rate * per_round, budget_bytes_s=budget,
                    bytes_per_round=per_round, scorable_hz=(float(lo), float(hi)), lowered=lowered,
                    scorable=bool(lo <= rate <= hi))
