"""The virtual-spring IBVS controller (Ozawa & Chaumette, eq. 56), with consistent signs.

Inputs, all in body FLU (x forward, y left, z up; thrust axis ``e = (0, 0, 1)``):

* ``s``, ``s_star``: features ``[x_n, y_n, a_n, alpha]`` (m, m, m, rad), see
  :mod:`companion.moments`;
* ``P`` (4, 6): body Jacobian of ``s`` (:func:`companion.jacobian.body_jacobian`);
* ``y``: unit gravity direction in the body (level: ``(0, 0, -1)``), from the
  attitude or the accelerometer. **Not** the paper's eq. 43, which is another vector;
* ``omega``: body rate (rad/s).

Output: collective thrust ``tau1`` (N, along +z body) and body torque ``tau2``
(N m, FLU)::

    ds_h = (x_n - x_n*, y_n - y_n*),  ds_v = (a_n - a_n*, wrap(alpha - alpha*))
    tau1 = e . (-P_sv1^T K_v ds_v) + m g / (-e^T y)
    H_h  = m g P_sh1 (I + e e^T / (e^T y)^2) [y]x
    tau2 = -P_sv2^T K_v ds_v - H_h^T ds_h + [y]x K (y - e_g) - gamma omega,  e_g = (0, 0, -1)

Deviations from the printed paper, all checked in closed loop:

* the signs of ``P_sh1`` / ``P_sv1`` (see :mod:`companion.jacobian`) and the
  gravity direction ``y`` (eq. 43 is not it);
* the printed spring ``K = 10 I`` is too weak above ~1.1 m: linearised, the
  camera rotation feeds the tilt back positively with gain ``m g a_n`` (N m
  per rad), so the tilt loop is stable only if ``k > m g a_n``. The Case 1
  files use ``K = 100 I`` (``m g a_n = 48.6`` at 5.5 m);
* ``-e^T y`` is floored at 0.1 (tilt beyond ~84 deg) so that the gravity
  compensation stays finite; the paper leaves it unbounded.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field

import numpy as np

from ibvs_common.frames import floats
from companion.moments import wrap_alpha

__all__ = ["VirtualSpringGains", "ControlOutput", "virtual_spring_control", "feature_error"]

_MIN_COS_TILT = 0.1


MAX_GAIN = 1e6
"""Gains (and the mass) above this are refused: eq. 56's torque would overflow the float path."""


@dataclass(frozen=True)
class VirtualSpringGains:
    """Model and gains of eq. 56.

    Attributes
    ----------
    mass_kg: vehicle mass used for gravity compensation (kg).
    k_v: ``K_v`` diagonal: (N per m of ``a_n`` error, N m per rad of ``alpha`` error).
    k_spring: ``K`` diagonal of the virtual spring on the gravity direction (N m).
    gamma: rotational damping (N m s / rad).
    gravity_m_s2: gravitational acceleration (m/s^2).
    """

    mass_kg: float
    k_v: tuple[float, float] = (1.0, 1.0)
    k_spring: tuple[float, float, float] = (100.0, 100.0, 100.0)
    gamma: float = 1.5
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        if not self.mass_kg > 0:
            raise ValueError(f"mass_kg must be > 0, got {self.mass_kg}")
        if len(self.k_v) != 2 or len(self.k_spring) != 3:
            raise ValueError("k_v needs 2 values and k_spring 3 values")
        if not all(math.isfinite(v) and 0 <= v <= MAX_GAIN for v in (*self.k_v, *self.k_spring, self.gamma, self.mass_kg)):
            raise ValueError(f"gains and mass must be finite and in 0-{MAX_GAIN:g}")
        if not (math.isfinite(self.gravity_m_s2) and 0.1 <= self.gravity_m_s2 <= 100.0):
            raise ValueError("gravity_m_s2 must be in 0.1-100 m/s^2")


@dataclass(frozen=True)
class ControlOutput:
    """Collective thrust (N, +z body FLU) and body torque (N m, FLU)."""

    thrust_n: float
    torque_nm: np.ndarray = field(repr=True)


def feature_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """``s - s*`` (4,) with the orientation difference wrapped to (-pi/2, pi/2]."""
    ds = np.asarray(s, dtype=float) - np.asarray(s_star, dtype=float)
    ds[3] = wrap_alpha(float(ds[3]))
    return ds


def virtual_spring_control(
    s: np.ndarray,
    jacobian: np.ndarray,
    s_star: np.ndarray,
    gravity_dir_flu: np.ndarray,
    omega_flu_rad_s: np.ndarray,
    gains: VirtualSpringGains,
) -> ControlOutput:
    """Thrust (N) and torque (N m, FLU) of eq. 56; see the module docstring.

    At ``s = s*``, level and at rest it returns ``(m g, 0)``.
    """
    (sx_, sy_, sa, salpha), (tx_, ty_, ta, talpha) = floats(s), floats(s_star)  # as feature_error, in floats
    dx, dy, da, dalpha = sx_ - tx_, sy_ - ty_, sa - ta, wrap_alpha(salpha - talpha)
    P = jacobian.tolist() if isinstance(jacobian, np.ndarray) else [list(row) for row in jacobian]
    yx, yy, yz = floats(gravity_dir_flu)
    m_g = gains.mass_kg * gains.gravity_m_s2
    kv_a, kv_alpha = gains.k_v[0] * da, gains.k_v[1] * dalpha  # K_v ds_v

    cos_tilt = max(-yz, _MIN_COS_TILT)
    thrust = -(P[2][2] * kv_a + P[3][2] * kv_alpha) + m_g / cos_tilt

    # H_h = m g P_sh1 diag(1, 1, 1 + 1/(e^T y)^2) [y]x, in plain floats (3-vector numpy costs more
    # than the arithmetic here); [y]x = [[0, -yz, yy], [yz, 0, -yx], [-yy, yx, 0]]
    weight_z = 1.0 + 1.0 / (cos_tilt * cos_tilt)
    rows = [(P[i][0], P[i][1], P[i][2] * weight_z) for i in (0, 1)]
    h_h = [(m_g * (yz * b - yy * c), m_g * (-yz * a + yx * c), m_g * (yy * a - yx * b)) for a, b, c in rows]
    kx, ky, kz = gains.k_spring
    sx, sy, sz = kx * yx, ky * yy, kz * (yz + 1.0)  # K (y - e_g)
    spring = (-yz * sy + yy * sz, yz * sx - yx * sz, -yy * sx + yx * sy)  # [y]x K (y - e_g)
    omega, gamma, (pa, palpha) = floats(omega_flu_rad_s), gains.gamma, (P[2], P[3])
    (hx0, hy0, hz0), (hx1, hy1, hz1) = h_h
    torque = np.array([
        -(pa[3] * kv_a + palpha[3] * kv_alpha) - (hx0 * dx + hx1 * dy) + spring[0] - gamma * omega[0],
        -(pa[4] * kv_a + palpha[4] * kv_alpha) - (hy0 * dx + hy1 * dy) + spring[1] - gamma * omega[1],
        -(pa[5] * kv_a + palpha[5] * kv_alpha) - (hz0 * dx + hz1 * dy) + spring[2] - gamma * omega[2],
    ])
    return ControlOutput(thrust_n=thrust, torque_nm=torque)
