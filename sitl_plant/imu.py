"""Inertial sensors: gyroscope and accelerometer (body FLU), with seeded white noise.

The accelerometer measures specific force ``R^T (a - g)`` (m/s^2, FLU; level at
rest: ``(0, 0, +9.81)``); the gyroscope the body rate (rad/s, FLU). Noise is
white Gaussian with the given standard deviations, plus a constant gyro bias.
Readings saturate as a MEMS IMU's do: +-2000 deg/s (34.9 rad/s) and +-16 g; a touchdown's
one-step jolt reads as full scale, not as 40 g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import floats

__all__ = ["ImuNoise", "ImuSample", "Imu", "GYRO_FULL_SCALE_RAD_S", "ACCEL_FULL_SCALE_M_S2"]

GYRO_FULL_SCALE_RAD_S = 2000.0 * np.pi / 180.0
ACCEL_FULL_SCALE_M_S2 = 16 * 9.80665


@dataclass(frozen=True)
class ImuNoise:
    """Standard deviations: gyro (rad/s), accel (m/s^2); constant gyro bias (rad/s, FLU)."""

    gyro_rad_s: float = 0.0
    accel_m_s2: float = 0.0
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading as plain floats (the plant samples it every 1 ms step): gyro (rad/s, FLU),
    specific force (m/s^2, FLU)."""

    gyro_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


class Imu:
    """Adds seeded noise to true rate and specific force."""

    def __init__(self, noise: ImuNoise = ImuNoise(), seed: int = 0):
        self.noise = noise
        self._rng = np.random.default_rng(seed)

    def sample(self, omega_flu_rad_s: np.ndarray, specific_force_flu_m_s2: np.ndarray) -> ImuSample:
        n = self.noise
        bx, by, bz = n.gyro_bias_rad_s
        wx, wy, wz = floats(omega_flu_rad_s)
        gyro = (wx + bx, wy + by, wz + bz)
        accel = floats(specific_force_flu_m_s2)
        if n.gyro_rad_s > 0:
            ex, ey, ez = self._rng.normal(0.0, n.gyro_rad_s, 3).tolist()
            gyro = (gyro[0] + ex, gyro[1] + ey, gyro[2] + ez)
        if n.accel_m_s2 > 0:
            ex, ey, ez = self._rng.normal(0.0, n.accel_m_s2, 3).tolist()
            accel = (accel[0] + ex, accel[1] + ey, accel[2] + ez)
        return ImuSample(_saturated(gyro, GYRO_FULL_SCALE_RAD_S), _saturated(accel, ACCEL_FULL_SCALE_M_S2))


def _saturated(v, full_scale: float) -> tuple[float, float, float]:
    """``v`` clipped to +-full_scale (NaN stays NaN, as np.clip leaves it), plain floats: np.clip costs 3 us."""
    if -full_scale <= min(v) and max(v) <= full_scale:  # the usual case; a NaN fails it and is looked at below
        return tuple(v)
    return tuple(x if -full_scale <= x <= full_scale or x != x else math.copysign(full_scale, x) for x in v)
