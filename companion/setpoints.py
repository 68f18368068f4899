"""Thrust (N) and torque (N m, FLU) -> normalized MAVLink setpoints, with saturation counts.

``rates``: SET_ATTITUDE_TARGET, type_mask 128 (attitude ignored), body rates
FRD rad/s and thrust [0, 1]. The torque is flown through the flight
controller's rate loop ``tau = k (rate_sp - gyro)`` by sending
``rate_sp = gyro + tau / k``, with ``gyro`` the rate of the same IMU sample
the FC uses (exact against sitl-plant; against PX4 set ``k`` to its rate-loop
gains). ``torque``: SET_ACTUATOR_CONTROL_TARGET group 0, controls = roll,
pitch, yaw torque / ``torque_max_nm`` (FRD) and thrust, each in [-1, 1] / [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.config import OutputConfig

__all__ = ["RateCommand", "TorqueCommand", "SetpointMapper"]


@dataclass(frozen=True)
class RateCommand:
    """Body rates (rad/s, FRD) and thrust [0, 1]."""

    rates_frd_rad_s: np.ndarray
    thrust_norm: float


@dataclass(frozen=True)
class TorqueCommand:
    """Normalized torque [-1, 1] (FRD roll, pitch, yaw) and thrust [0, 1]."""

    torque_frd_norm: np.ndarray
    thrust_norm: float


@dataclass
class SetpointMapper:
    """Maps controller outputs to one of the two commands, counting saturation."""

    config: OutputConfig
    thrust_saturations: int = 0
    torque_saturations: int = 0
    _flip: np.ndarray = field(default_factory=lambda: np.array([1.0, -1.0, -1.0]), repr=False)

    def _thrust(self, thrust_n: float) -> float:
        value = thrust_n / self.config.thrust_max_n
        if not 0.0 <= value <= 1.0:
            self.thrust_saturations += 1
            value = min(max(value, 0.0), 1.0)
        return value

    def map(self, thrust_n: float, torque_flu_nm: np.ndarray, gyro_flu_rad_s: np.ndarray) -> RateCommand | TorqueCommand:
        thrust = self._thrust(thrust_n)
        if self.config.mode == "rates":
            rates_flu = gyro_flu_rad_s + torque_flu_nm / np.asarray(self.config.rate_gain_nm_s)
            return RateCommand(self._flip * rates_flu, thrust)
        torque = self._flip * torque_flu_nm / np.asarray(self.config.torque_max_nm)
        if np.any(np.abs(torque) > 1.0):
            self.torque_saturations += 1
            torque = np.clip(torque, -1.0, 1.0)
        return TorqueCommand(torque, thrust)
