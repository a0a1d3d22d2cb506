"""Actuator faults: motor efficiency loss and propeller damage.

* ``MotorEfficiencyLoss``: one motor's thrust (and its yaw reaction) falls to
  ``final_efficiency`` of nominal, abruptly (``ramp_s = 0``) or linearly over ``ramp_s``, as
  the motor-fault cases of the RflyMAD data set (Le et al. 2023).  The mixer does not know:
  the rate and velocity loops absorb the loss until they saturate.
* ``PropDamage``: a chipped or bent propeller: thrust loss as above plus a rotor imbalance,
  a force rotating with the rotor, amplitude ``vibration_m_s2`` (as acceleration of the
  vehicle) at the hover rotor speed, growing with the square of the rotor speed.  The IMU
  samples it (aliased: the rotor turns at ~120 Hz, the IMU samples at 250 Hz); its effect on
  the motion averages out over a turn and is not simulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Fault, check_finite, ramp


def _check_motor(obj, motor: int) -> None:
    if not (isinstance(motor, (int, np.integer)) and 0 <= int(motor) <= 3):
        raise ValueError(f"{type(obj).__name__}: motor must be 0..3 (PX4 order FR, RL, FL, RR), got {motor!r}")


@dataclass(frozen=True)
class MotorEfficiencyLoss(Fault):
    """One motor loses thrust efficiency from ``onset_s``.

    Parameters
    ----------
    onset_s : float
        Fault start (s).
    motor : int
        Motor index 0..3 (PX4 quad-X order: front-right, rear-left, front-left, rear-right).
    final_efficiency : float
        Thrust of the motor after the ramp, as a fraction of nominal (0..1).
    ramp_s : float
        Duration of the decline (s); 0 = abrupt.
    """

    onset_s: float = 20.0
    motor: int = 0
    final_efficiency: float = 0.6
    ramp_s: float = 40.0

    kind = "motor_loss"
    magnitude_unit = "thrust efficiency lost by the motor (-)"

    def __post_init__(self) -> None:
        check_finite(self, self.onset_s, self.final_efficiency, self.ramp_s)
        _check_motor(self, self.motor)
        if not 0.0 <= self.final_efficiency <= 1.0:
            raise ValueError(f"final_efficiency must be within 0..1, got {self.final_efficiency}")
        if self.ramp_s < 0:
            raise ValueError(f"ramp_s must be >= 0, got {self.ramp_s}")

    def _loss(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return ramp(t_s, self.onset_s, self.ramp_s) * (1.0 - self.final_efficiency)

    def motor_efficiency(self, t_s: ArrayLike) -> NDArray[np.float64]:
        eff = np.ones((np.asarray(t_s).shape[0], 4))
        eff[:, int(self.motor)] -= self._loss(t_s)
        return eff

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return self._loss(t_s)


@dataclass(frozen=True)
class PropDamage(Fault):
    """A damaged propeller from ``onset_s``: thrust loss plus a rotor imbalance vibration.

    Parameters
    ----------
    onset_s : float
        Fault start (s).
    motor : int
        Motor index 0..3 (PX4 order).
    thrust_loss : float
        Fraction of the rotor's thrust lost after the ramp (0..1).
    vibration_m_s2 : float
        Imbalance vibration amplitude at the hover rotor speed after the ramp (m/s^2).
    ramp_s : float
        Growth of the damage (s); 0 = at once (a strike).
    """

    onset_s: float = 20.0
    motor: int = 0
    thrust_loss: float = 0.25
    vibration_m_s2: float = 4.0
    ramp_s: float = 30.0

    kind = "prop_damage"
    magnitude_unit = "thrust fraction lost by the rotor (-)"

    def __post_init__(self) -> None:
        check_finite(self, self.onset_s, self.thrust_loss, self.vibration_m_s2, self.ramp_s)
        _check_motor(self, self.motor)
        if not 0.0 <= self.thrust_loss <= 1.0:
            raise ValueError(f"thrust_loss must be within 0..1, got {self.thrust_loss}")
        if self.vibration_m_s2 < 0 or self.ramp_s < 0:
            raise ValueError("vibration_m_s2 and ramp_s must be >= 0")

    def motor_efficiency(self, t_s: ArrayLike) -> NDArray[np.float64]:
        eff = np.ones((np.asarray(t_s).shape[0], 4))
        eff[:, int(self.motor)] -= ramp(t_s, self.onset_s, self.ramp_s) * self.thrust_loss
        return eff

    def vibration(self, t_s: ArrayLike) -> tuple[int, NDArray[np.float64]]:
        return int(self.motor), ramp(t_s, self.onset_s, self.ramp_s) * self.vibration_m_s2

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return ramp(t_s, self.onset_s, self.ramp_s) * self.thrust_loss
