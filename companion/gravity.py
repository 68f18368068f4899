"""The gravity direction in the body, ``y`` (unit, FLU; level: (0, 0, -1)), two ways.

* from the flight controller's attitude: ``y = R^T (0, 0, -1)``; it does not
  depend on the heading, so yaw drift or a missing magnetometer do not matter;
* from a complementary filter of gyro and accelerometer alone (the paper's
  "no magnetometer" claim): propagate ``dy/dt = y x omega`` with the gyro and
  pull toward ``-f / |f|`` (the accelerometer's specific force ``f`` points up
  at rest) with gain ``k`` (1/s). Under sustained acceleration the pull is
  biased by ``a / g``; the gain trades that against gyro drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ibvs_common.frames import gravity_direction

__all__ = ["GravityConfig", "gravity_from_attitude", "ComplementaryGravity"]


@dataclass(frozen=True)
class GravityConfig:
    """Gravity direction from the FCU ``attitude`` or a ``complementary`` filter (gyro + accelerometer)."""

    source: Literal["attitude", "complementary"] = "attitude"
    accel_gain_1_s: float = 0.5

    def __post_init__(self) -> None:
        if self.source not in ("attitude", "complementary"):
            raise ValueError("source must be attitude or complementary")


def gravity_from_attitude(quat_enu_flu: np.ndarray) -> np.ndarray:
    """``y`` (FLU) of an attitude quaternion (FLU -> world z-up)."""
    return gravity_direction(quat_enu_flu)


class ComplementaryGravity:
    """Gyro-propagated, accelerometer-corrected gravity direction (FLU)."""

    def __init__(self, accel_gain_1_s: float = 0.5):
        self.gain = accel_gain_1_s
        self.y: np.ndarray | None = None

    def update(self, gyro_flu_rad_s: np.ndarray, accel_flu_m_s2: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance by ``dt_s`` with one IMU sample; returns the new ``y``. A non-finite sample is
        skipped (the estimate is kept), so one bad packet cannot poison the filter."""
        f = np.asarray(accel_flu_m_s2, dtype=float)
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(gyro_flu_rad_s)) and math.isfinite(dt_s)):
            return self.y if self.y is not None else np.array([0.0, 0.0, -1.0])
        norm_f = math.sqrt(float(f @ f))
        measured = -f / norm_f if norm_f > 1e-3 else None
        if self.y is None:
            self.y = measured if measured is not None else np.array([0.0, 0.0, -1.0])
            return self.y
        y, w = self.y, np.asarray(gyro_flu_rad_s, dtype=float)
        y = y + dt_s * np.array([y[1] * w[2] - y[2] * w[1], y[2] * w[0] - y[0] * w[2], y[0] * w[1] - y[1] * w[0]])
        if measured is not None:
            y = y + min(self.gain * dt_s, 1.0) * (measured - y)
        self.y = y / math.sqrt(float(y @ y))
        return self.y
