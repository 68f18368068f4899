"""The error of the attitude a flight controller reports: a constant bias and a slowly wandering
noise, as a real estimator's (an EKF's attitude error is correlated over seconds, not white).

The reported attitude is the true one turned by ``bias * noise`` (small rotations about body FLU).
Each noise angle is a first-order Gauss-Markov process of standard deviation ``noise_deg`` and
correlation time ``time_s``, exactly discretized per step and seeded.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_common.frames import quat_from_euler, quat_multiply

__all__ = ["AttitudeError"]


class AttitudeError:
    """``bias_deg`` (roll, pitch, yaw; deg), noise s.d. ``noise_deg`` (deg, each axis), correlation
    time ``time_s`` (s), advanced every ``dt_s``."""

    _BLOCK = 4096

    def __init__(self, bias_deg, noise_deg: float, time_s: float, dt_s: float, seed: int = 0):
        self.bias = quat_from_euler(*(math.radians(v) for v in bias_deg)) if any(bias_deg) else None
        self.sigma_rad = math.radians(noise_deg)
        self.decay = math.exp(-dt_s / time_s) if time_s > 0 else 0.0
        self.drive = self.sigma_rad * math.sqrt(1.0 - self.decay**2)
        self.angles_rad = [0.0, 0.0, 0.0]
        if self.sigma_rad > 0:
            self._rng = np.random.default_rng((seed, 0xA77E))
            self.angles_rad = (self.sigma_rad * self._rng.standard_normal(3)).tolist()  # stationary from the start
            self._draws, self._next = [], 0

    @property
    def quat(self) -> np.ndarray | None:
        """The error rotation ``bias * noise`` (w, x, y, z), None if there is none."""
        if self.sigma_rad <= 0:
            return self.bias
        noise = quat_from_euler(*self.angles_rad)
        return noise if self.bias is None else quat_multiply(self.bias, noise)

    def advance(self) -> None:
        """One step of the noise."""
        if self.sigma_rad <= 0:
            return
        if self._next == len(self._draws):
            self._draws, self._next = self._rng.standard_normal((self._BLOCK, 3)).tolist(), 0
        z = self._draws[self._next]
        self._next += 1
        a, d = self.decay, self.drive
        x, y, w = self.angles_rad
        self.angles_rad = [a * x + d * z[0], a * y + d * z[1], a * w + d * z[2]]

    def reported(self, true_quat: np.ndarray) -> np.ndarray:
        """The attitude the flight controller reports for ``true_quat`` (w, x, y, z; FLU -> ENU)."""
        error = self.quat
        return true_quat if error is None else quat_multiply(true_quat, error)
