"""Which MAVLink messages feed the aligner: one statement for tlog replay and the live monitor.

The aligner needs a state stream (LOCAL_POSITION_NED), an attitude stream and a
control stream; it also reads the vehicle's heartbeat (armed), landed state,
estimator status and one IMU stream.  Some streams are only fallbacks of a
primary one (``FALLBACKS``): ATTITUDE when there is no ATTITUDE_QUATERNION,
VFR_HUD throttle when there is no ATTITUDE_TARGET, SERVO_OUTPUT_RAW when there is
no ACTUATOR_OUTPUT_STATUS (PX4 sends both; the aligner takes the motors from the
float outputs first, so the integer PWM copy adds nothing but cost: a sixth of
the messages of a PX4 feed), HIGHRES_IMU when there is no SCALED_IMU (SCALED_IMU
is the autopilot-calibrated reading without the estimator's bias correction).
A primary that stops later is not replaced by its fallback: the stream is then
reported missing, as any other.  A replay knows every type in the file before
decoding (``feed_types``); a live link learns them as they come
(``FeedFilter``): both drop a fallback once its primary is there, from this
one table.
"""

from __future__ import annotations

from typing import Callable, Iterable

from ..telemetry.link import message_id

POSITION_TYPES = ("LOCAL_POSITION_NED",)
ATTITUDE_TYPES = ("ATTITUDE_QUATERNION", "ATTITUDE")
CONTROL_TYPES = ("ATTITUDE_TARGET", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "VFR_HUD")
IMU_TYPES = ("SCALED_IMU", "HIGHRES_IMU")
EXTRA_TYPES = ("HEARTBEAT", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS")
MESSAGE_TYPES = POSITION_TYPES + ATTITUDE_TYPES + CONTROL_TYPES + IMU_TYPES + EXTRA_TYPES + ("BAD_DATA",)
"""Every MAVLink message the aligner uses (pass to ``recv_match(type=...)``)."""

STATE_STREAM = POSITION_TYPES[0]
"""The stream whose rate is the sample rate (one sample per state message)."""

REQUIRED_STREAMS = {
    "position": POSITION_TYPES,
    "attitude": ATTITUDE_TYPES,
    "control": CONTROL_TYPES,
}

FALLBACKS = {"ATTITUDE": "ATTITUDE_QUATERNION", "VFR_HUD": "ATTITUDE_TARGET", "SERVO_OUTPUT_RAW": "ACTUATOR_OUTPUT_STATUS",
             "HIGHRES_IMU": "SCALED_IMU"}
"""fallback type -> its primary: the fallback is not fed once the primary is present."""

_PRIMARIES = frozenset(FALLBACKS.values())
_IDS = {t: message_id(t) for t in MESSAGE_TYPES if t != "BAD_DATA"}
_TYPE_OF = {i: t for t, i in _IDS.items()}
_REFUSED_ONCE = {p: frozenset(_IDS[f] for f, q in FALLBACKS.items() if q == p) for p in _PRIMARIES}


def feed_types(present: Iterable[str]) -> list[str]:
    """The message types to decode from a file holding ``present`` types (batch form)."""
    present = set(present)
    return [t for t in MESSAGE_TYPES if not (t in FALLBACKS and FALLBACKS[t] in present)]


class FeedFilter:
    """Streaming form of ``feed_types``: ``accept(mtype)`` once per message, in arrival order."""

    __slots__ = ("_seen", "refused_ids", "on_refused")

    def __init__(self, on_refused: Callable[[frozenset[int]], None] | None = None) -> None:
        self._seen: set[str] = set()
        #: message ids ``accept`` refuses from now on (fallbacks whose primary came): a decoder
        #: may leave them undecoded
        self.refused_ids: frozenset[int] = frozenset()
        #: called with the new ``refused_ids`` whenever they grow (at most once per primary)
        self.on_refused = on_refused

    def accept(self, mtype: str) -> bool:
        """True when a message of this type is fed to the aligner."""
        if mtype in _PRIMARIES:
            if mtype not in self._seen:
                self._seen.add(mtype)
                self.refused_ids = self.refused_ids | _REFUSED_ONCE[mtype]
                if self.on_refused is not None:
                    self.on_refused(self.refused_ids)
            return True
        primary = FALLBACKS.get(mtype)
        return primary is None or primary not in self._seen

    @staticmethod
    def type_of(msgid: int) -> str:
        """The name of one of the aligner's message ids (``"ATTITUDE"`` for 30), else ``"UNKNOWN_<id>"``."""
        return _TYPE_OF.get(msgid, f"UNKNOWN_{msgid}")
