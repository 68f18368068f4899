"""Vertical speed (m/s, world up) of the camera over the landmark plane, for the hold.

The hold flies eq. 56 at ``s = s*``: level at the thrust that carries the weight, so
on its own it keeps whatever vertical speed the vehicle had when the frames stopped.
This estimate lets it brake (:func:`hold_thrust_n`):

* while frames come, an alpha-beta filter on the height above the landmark plane
  (m): ``a_n`` of the gravity-aligned view (:func:`companion.level.level_height`),
  which is that height whatever the tilt;
* between frames (and through a stall), the accelerometer: the world-up acceleration
  is ``-y . f - g`` for the specific force ``f`` (m/s^2, body FLU) and the gravity
  direction ``y`` (unit, body FLU).

Pure: stamps and samples are passed in.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_common.frames import floats

__all__ = ["VerticalSpeed", "hold_thrust_n"]

_ALPHA, _BETA = 0.5, 0.2
"""The alpha-beta filter of the height per frame (~33 ms): the level mode's feature-rate defaults."""
_MAX_GAP_S = 1.0
"""Frames further apart than this start the filter again."""


class VerticalSpeed:
    """World-up speed estimate (m/s): frames' height rate, propagated with the accelerometer."""

    def __init__(self, gravity_m_s2: float):
        self.gravity_m_s2 = gravity_m_s2
        self.up_m_s: float | None = None
        self._height_m: float | None = None
        self._rate_m_s = 0.0
        self._stamp_s = -math.inf

    def reset(self) -> None:
        """Forget everything (a flight-controller restart)."""
        self.up_m_s, self._height_m, self._rate_m_s, self._stamp_s = None, None, 0.0, -math.inf

    def on_height(self, height_m: float, stamp_s: float) -> None:
        """One frame's height above the landmark plane (m) at its exposure stamp (s)."""
        if not math.isfinite(height_m) or not stamp_s > self._stamp_s:
            return
        dt = stamp_s - self._stamp_s
        if self._height_m is None or dt > _MAX_GAP_S:
            self._height_m, self._rate_m_s, self._stamp_s = height_m, 0.0, stamp_s
            return
        residual = height_m - (self._height_m + dt * self._rate_m_s)
        self._height_m += dt * self._rate_m_s + _ALPHA * residual
        self._rate_m_s += _BETA / dt * residual
        self._stamp_s = stamp_s
        self.up_m_s = self._rate_m_s

    def on_imu(self, accel_flu_m_s2: np.ndarray, gravity_dir_flu: np.ndarray, dt_s: float) -> None:
        """Propagate by one IMU sample (specific force m/s^2 and gravity direction, body FLU)."""
        if self.up_m_s is None:
            return
        fx, fy, fz = floats(accel_flu_m_s2)
        yx, yy, yz = floats(gravity_dir_flu)
        up = self.up_m_s - (yx * fx + yy * fy + yz * fz + self.gravity_m_s2) * dt_s
        if math.isfinite(up):
            self.up_m_s = up


def hold_thrust_n(weight_thrust_n: float, up_m_s: float | None, damping_1_s: float, gravity_m_s2: float) -> float:
    """The hold's thrust (N): ``weight_thrust_n`` (eq. 56 at ``s = s*``: ``m g / cos(tilt)``) scaled so
    that it also brakes, ``m (g - damping up) / cos(tilt)``; the braking part bounded to half a g
    either way so that the rotors keep a margin for the attitude. Without an estimate (``None``) the
    weight thrust alone."""
    if up_m_s is None or damping_1_s <= 0:
        return weight_thrust_n
    brake = max(-0.5 * gravity_m_s2, min(0.5 * gravity_m_s2, -damping_1_s * up_m_s))
    return weight_thrust_n * (1.0 + brake / gravity_m_s2)
