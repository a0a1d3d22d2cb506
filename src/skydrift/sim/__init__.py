"""The built-in closed-loop quadrotor simulator (x500): dynamics, sensors, estimator, controller, missions.

``simulate(scenario, attack=None, seed=0, ...)`` flies a mission and returns a
``SimulatedFlight`` (MAVLink-exact telemetry, ground truth, metadata).  The simulator is
deliberately richer than the detector's prediction model (a drawn airframe with thrust-curve,
per-motor, battery, flapping and inertia mismatch, vibration-level IMU noise, PX4's gyro
filtering, wind, an estimator in the loop) and does not import it.  ``mavlink_out`` writes
its MAVLink stream (tlog, live UDP).
"""

from __future__ import annotations

from .controller import CascadeController, ControllerParams
from .estimator import RATIO_NAMES, ComplementaryEstimator, EstimatorParams
from .flight import SimConfig, SimulatedFlight, Truth, simulate, warm_up
from .missions import SCENARIOS, Mission, Reference
from .sensors import SensorErrors, SensorParams
from .mavlink_out import MavlinkFrames
from .vehicle import PRESETS, Quadrotor, RigidBodyState, VehicleParams
from .wind import WindModel

__all__ = [
    "CascadeController", "ComplementaryEstimator", "ControllerParams", "EstimatorParams", "MavlinkFrames", "Mission", "PRESETS",
    "Quadrotor", "RATIO_NAMES", "Reference", "RigidBodyState", "SCENARIOS", "SensorErrors", "SensorParams",
    "SimConfig", "SimulatedFlight", "Truth", "VehicleParams", "WindModel", "simulate", "warm_up",
]
