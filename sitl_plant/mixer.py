"""Four-rotor allocation of the paper's eq. 65 with per-rotor thrust limits.

Rotors in '+' layout, body FLU: 1 front (+x), 2 left (+y), 3 back (-x),
4 right (-y), all thrusting along +z body. Each rotor i gives thrust ``f_i``
(N) and the wrench rows of eq. 65::

    u = (T, tau_x, tau_y, tau_z) = M^T f,   M = [[1,  0, -l,  k],
                                                 [1,  l,  0, -k],
                                                 [1,  0,  l,  k],
                                                 [1, -l,  0, -k]]

with arm ``l`` (m) and torque ratio ``k`` (m). The demanded wrench is mapped
to rotor thrusts with ``f = M^-T u``, each clamped to ``[f_min, f_max]``
(plain per-rotor clipping, no attitude priority), and the wrench the rotors
really produce is returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import floats

__all__ = ["RotorLimits", "Mixer"]


@dataclass(frozen=True)
class RotorLimits:
    """Per-rotor thrust range (N). The paper models none: use ``-inf, inf`` for that."""

    min_n: float = 0.0
    max_n: float = 6.0

    def __post_init__(self) -> None:
        if not self.min_n < self.max_n:
            raise ValueError(f"rotor thrust min {self.min_n} must be below max {self.max_n}")


class Mixer:
    """Wrench (N, N m FLU) <-> rotor thrusts (N) for the '+' quadrotor of eq. 65."""

    def __init__(self, arm_m: float = 0.30, torque_ratio_m: float = 0.0158, limits: RotorLimits = RotorLimits()):
        l, k = arm_m, torque_ratio_m
        self.allocation = np.array([[1, 0, -l, k], [1, l, 0, -k], [1, 0, l, k], [1, -l, 0, -k]], dtype=float)
        # the inverse allocation's rows as plain floats: a 4x4 numpy product costs 2 us
        self._inverse_rows = [tuple(row) for row in np.linalg.inv(self.allocation.T).tolist()]
        self.limits = limits

    def _demanded(self, thrust_n: float, torque_nm) -> list[float]:
        """Unclamped rotor thrusts (N) of a demand: ``M^-T u`` in plain floats (a 4x4 numpy product costs 2 us)."""
        tx, ty, tz = floats(torque_nm)
        return [a * thrust_n + b * tx + c * ty + d * tz for a, b, c, d in self._inverse_rows]

    def _within(self, demanded: list[float]) -> bool:
        """Every rotor thrust inside the limits (a NaN is not)."""
        return self.limits.min_n <= min(demanded) and max(demanded) <= self.limits.max_n

    def rotor_thrusts(self, thrust_n: float, torque_nm: np.ndarray) -> tuple[np.ndarray, bool]:
        """Clamped rotor thrusts (4,) in N and whether any rotor saturated."""
        demanded = self._demanded(thrust_n, torque_nm)
        if self._within(demanded):
            return np.array(demanded), False
        return np.clip(demanded, self.limits.min_n, self.limits.max_n), True

    def wrench(self, rotor_thrusts_n: np.ndarray) -> tuple[float, np.ndarray]:
        """Collective thrust (N) and torque (N m, FLU) of the given rotor thrusts."""
        u = self.allocation.T @ rotor_thrusts_n
        return float(u[0]), u[1:]

    def realise(self, thrust_n: float, torque_nm) -> tuple[float, tuple[float, float, float], bool]:
        """The wrench the rotors actually produce for a demand (torque: 3 floats), and the saturation
        flag. Within the limits that is the demand itself (``torque_nm`` returned as given: callers
        do not modify it), without the round trip's rounding."""
        demanded = self._demanded(thrust_n, torque_nm)
        if self._within(demanded):
            return float(thrust_n), torque_nm, False
        thrust, torque = self.wrench(np.clip(demanded, self.limits.min_n, self.limits.max_n))
        return thrust, tuple(torque.tolist()), True
