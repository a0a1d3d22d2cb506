"""The built-in closed-loop quadrotor simulator (x500): dynamics, sensors, estimator, controller, missions.

``simulate(scenario, attack=None, seed=0, ...)`` flies a mission and returns a
``SimulatedFlight`` (MAVLink-exact telemetry, ground truth, metadata).  The simulator is
deliberately richer than the detector's prediction model (motor lag, drag, wind, sensor
noise and biases, an estimator in the loop) and does not import it.
"""

from __future__ import annotations

from .controller import CascadeController, ControllerParams
from .estimator import RATIO_NAMES, ComplementaryEstimator, EstimatorParams
from .flight import SimConfig, SimulatedFlight, Truth, simulate
from .missions import SCENARIOS, Mission, Reference
from .sensors import SensorErrors, SensorParams
from .vehicle import Quadrotor, RigidBodyState, VehicleParams
from .wind import WindModel

__all__ = [
    "CascadeController", "ComplementaryEstimator", "ControllerParams", "EstimatorParams", "Mission",
    "Quadrotor", "RATIO_NAMES", "Reference", "RigidBodyState", "SCENARIOS", "SensorErrors", "SensorParams",
    "SimConfig", "SimulatedFlight", "Truth", "VehicleParams", "WindModel", "simulate",
]
