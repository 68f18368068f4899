"""Thrust (N) and torque (N m, FLU) -> normalized MAVLink setpoints, with saturation counts.

``rates``: SET_ATTITUDE_TARGET, type_mask 128 (attitude ignored), body rates
FRD rad/s and thrust [0, 1]; with ``rates_with_attitude``, type_mask 0 and the
attitude measured at the same sample as the attitude target, so that a flight
controller that integrates commanded rates into an attitude target (ArduCopter's
GUIDED) has it follow the vehicle instead of accumulating the rate errors. With
``attitude_from_spring``, type_mask 0 again, but the attitude is the one at which eq. 56's torque
less its damping is zero: the measured attitude turned by ``(tau + gamma gyro) / K`` about the
body's roll and pitch axes (``K`` the spring), with zero roll and pitch rates and the yaw as a rate
(as below), for a flight controller to fly with its own attitude and rate loops; ArduCopter's
GUIDED does that, where its rate loop is too weak to fly the torque (docs/ardupilot.md). The torque is flown through the flight
controller's rate loop ``tau = k (rate_sp - gyro)`` by sending
``rate_sp = gyro + tau / k``, with ``gyro`` the rate of the same IMU sample
the FC uses (exact against sitl-plant; against PX4 set ``k`` to its rate-loop
gains). ``torque``: SET_ACTUATOR_CONTROL_TARGET group 0, controls = roll,
pitch, yaw torque / ``torque_max_nm`` (FRD) and thrust, each in [-1, 1] / [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ibvs_common.frames import floats, flu_to_frd, quat_enu_flu_to_ned_frd, turned

__all__ = ["OutputConfig", "RateCommand", "TorqueCommand", "SetpointMapper"]


@dataclass(frozen=True)
class OutputConfig:
    """``rates`` (SET_ATTITUDE_TARGET body rates + thrust) or ``torque`` (SET_ACTUATOR_CONTROL_TARGET).

    Normalization must match the flight controller: thrust 1.0 = ``thrust_max_n`` (N), actuator
    control 1.0 = ``torque_max_nm`` (N m, FRD roll/pitch/yaw), and its rate loop
    ``tau = rate_gain_nm_s (rate_sp - gyro)`` (N m per rad/s); sitl-plant's FC_* parameters.
    With ``rate_gain_nm_s`` equal to eq. 56's ``gamma`` (the default, 1.5, for both) the gyro
    cancels out of ``rate_sp = gyro + tau / rate_gain`` and the flight controller's loop flies
    the damping on its own gyro.
    """

    mode: Literal["rates", "torque"] = "rates"
    rates_with_attitude: bool = False
    attitude_from_spring: bool = False
    thrust_max_n: float = 24.0
    torque_max_nm: tuple[float, float, float] = (2.0, 2.0, 0.5)
    rate_gain_nm_s: tuple[float, float, float] = (1.5, 1.5, 1.5)

    def __post_init__(self) -> None:
        if self.mode not in ("rates", "torque"):
            raise ValueError("mode must be rates or torque")
        values = (self.thrust_max_n, *self.torque_max_nm, *self.rate_gain_nm_s)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ValueError("thrust_max_n, torque_max_nm and rate_gain_nm_s must be finite and > 0")


@dataclass(frozen=True)
class RateCommand:
    """Body rates (rad/s, FRD) and thrust [0, 1]; optionally the attitude target (w, x, y, z:
    FRD -> NED) to send with them."""

    rates_frd_rad_s: tuple[float, float, float]
    thrust_norm: float
    attitude_ned_frd: np.ndarray | None = None


@dataclass(frozen=True)
class TorqueCommand:
    """Normalized torque [-1, 1] (FRD roll, pitch, yaw) and thrust [0, 1]."""

    torque_frd_norm: np.ndarray
    thrust_norm: float


@dataclass
class SetpointMapper:
    """Maps controller outputs to one of the two commands, counting saturation. ``spring``: eq.
    56's ``K`` in roll and pitch (N m/rad, FLU) and ``damping`` its ``gamma`` (N m s/rad), for
    ``attitude_from_spring``."""

    config: OutputConfig
    spring: tuple[float, float] = (100.0, 100.0)
    damping: float = 1.5
    thrust_saturations: int = 0
    torque_saturations: int = 0

    def _thrust(self, thrust_n: float) -> float:
        value = thrust_n / self.config.thrust_max_n
        if not 0.0 <= value <= 1.0:
            self.thrust_saturations += 1
            value = min(max(value, 0.0), 1.0)
        return value

    def map(self, thrust_n: float, torque_flu_nm: np.ndarray, gyro_flu_rad_s: np.ndarray,
            attitude_enu_flu: np.ndarray | None = None) -> RateCommand | TorqueCommand:
        """The command of eq. 56's thrust (N) and torque (N m, FLU) at the IMU sample's rate
        (rad/s, FLU) and attitude (w, x, y, z: FLU -> ENU; with ``rates_with_attitude``, or the
        spring's attitude from it with ``attitude_from_spring``)."""
        thrust = self._thrust(thrust_n)
        if self.config.mode == "rates":  # rate_sp = gyro + tau / rate_gain, FLU -> FRD, in plain floats
            (gx, gy, gz), (tx, ty, tz), (kx, ky, kz) = floats(gyro_flu_rad_s), floats(torque_flu_nm), self.config.rate_gain_nm_s
            if self.config.attitude_from_spring and attitude_enu_flu is not None:
                (sx, sy), d = self.spring, self.damping  # turned for 1 s at a rate = by that rotation vector
                target = np.array(turned(*floats(attitude_enu_flu), (tx + d * gx) / sx, (ty + d * gy) / sy, 0.0, 1.0))
                return RateCommand((0.0, 0.0, -(gz + tz / kz)), thrust, quat_enu_flu_to_ned_frd(target))
            attitude = None
            if self.config.rates_with_attitude and attitude_enu_flu is not None:
                attitude = quat_enu_flu_to_ned_frd(np.asarray(attitude_enu_flu, dtype=float))
            return RateCommand((gx + tx / kx, -(gy + ty / ky), -(gz + tz / kz)), thrust, attitude)
        torque = flu_to_frd(torque_flu_nm) / np.asarray(self.config.torque_max_nm)
        if np.any(np.abs(torque) > 1.0):
            self.torque_saturations += 1
            torque = np.clip(torque, -1.0, 1.0)
        return TorqueCommand(torque, thrust)
