"""Alignment: telemetry records -> aligned samples on the vehicle clock, for replay and live alike.

* ``streams``  which MAVLink messages feed the aligner (one table, a batch and a streaming face)
* ``mavlink``  ``MavlinkAligner``: the one MAVLink aligner (tlog replay and live links)
* ``zoh``      the one zero-order-hold aligner core (ULog and DataFlash)
* ``px4``, ``ardupilot``  ULog / DataFlash records onto their state timeline with ``zoh``
* ``airborne`` the one airborne rule: ``AirborneGate`` (streaming) and ``airborne_mask`` (batch)
* ``rate``     can a profile score the stream: rate over all state intervals, vehicle type
* ``logdata``, ``logs``  ``read_log(path) -> LogData``
"""

from .mavlink import ESTIMATOR_RATIO_FIELDS, ROW_FIELDS, AlignmentStats, MavlinkAligner, rows_to_arrays
from .streams import MESSAGE_TYPES, REQUIRED_STREAMS

__all__ = ["MavlinkAligner", "AlignmentStats", "rows_to_arrays", "ROW_FIELDS", "ESTIMATOR_RATIO_FIELDS",
           "MESSAGE_TYPES", "REQUIRED_STREAMS"]
