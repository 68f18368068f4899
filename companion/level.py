"""The ``level`` controller mode: the paper's law on gravity-aligned features, with feature-rate damping.

Two changes to the paper's eq. 56, nothing else (derivation: ``docs/level-mode.md``):

1. **Gravity-aligned virtual camera.** Each normalized point is turned into a
   virtual camera that keeps the heading but not roll and pitch: with ``R_t``
   the smallest rotation taking the gravity direction ``y`` (body FLU) to
   ``(0, 0, -1)``, the bearing ``b_c = (x, y, 1)`` becomes
   ``cR_r R_t cR_r^T b_c`` and the point its ``(b_x / b_z, b_y / b_z)``. The
   ground is then exactly parallel to the virtual image plane, the moments
   depend on position and heading only, and the camera rotation no longer
   feeds the tilt back (the paper's section 4.3): the spring need not beat
   ``m g a_n``. The Jacobian keeps the translational columns and the heading
   column of the virtual features (:func:`level_jacobian`).
2. **Damping from feature rates.** ``x_n, y_n, a_n`` of the virtual camera are
   the position in the heading frame (up to sign and scale), so their rates are
   the velocity, without rotation compensation. They are estimated per frame by
   an alpha-beta (steady-state constant-velocity Kalman) filter, and the errors
   fed to eq. 56 become ``ds + tau * ds/dt`` (``tau_lateral_s`` for x_n, y_n;
   ``tau_vertical_s`` for a_n): a spring-damper in each translation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.frames import CAMERA_FROM_BODY
from companion.jacobian import body_jacobian
from companion.moments import Moments, features_from_moments, interaction_from_moments

__all__ = ["LevelSettings", "leveling_rotation", "gravity_aligned_points", "level_jacobian", "level_features",
           "FeatureRateFilter", "damped_features"]


@dataclass(frozen=True)
class LevelSettings:
    """``enabled`` selects the level mode; damping times (s); alpha-beta filter gains (0-1, 0-2)."""

    enabled: bool = False
    tau_lateral_s: float = 0.8
    tau_vertical_s: float = 1.5
    rate_alpha: float = 0.5
    rate_beta: float = 0.2

    def __post_init__(self) -> None:
        if self.tau_lateral_s < 0 or self.tau_vertical_s < 0:
            raise ValueError("damping times must be >= 0")
        if not (0 < self.rate_alpha <= 1 and 0 < self.rate_beta < 4 - 2 * self.rate_alpha):
            raise ValueError("alpha-beta filter needs 0 < alpha <= 1 and 0 < beta < 4 - 2 alpha (stability)")


def leveling_rotation(gravity_dir_flu: np.ndarray) -> np.ndarray:
    """``R_t`` (3, 3): the smallest rotation with ``R_t @ y = (0, 0, -1)`` (removes roll and pitch)."""
    y = np.asarray(gravity_dir_flu, dtype=float)
    y = y / math.sqrt(float(y @ y))
    target = np.array([0.0, 0.0, -1.0])
    axis = np.array([y[1] * target[2] - y[2] * target[1], y[2] * target[0] - y[0] * target[2], y[0] * target[1] - y[1] * target[0]])
    s = math.sqrt(float(axis @ axis))
    c = float(y @ target)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        return np.diag([1.0, -1.0, -1.0])  # upside down: turn half way about x
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def gravity_aligned_points(points: np.ndarray, gravity_dir_flu: np.ndarray,
                           camera_from_body: np.ndarray = CAMERA_FROM_BODY) -> np.ndarray:
    """Normalized points (N, 2) of the real camera -> the same bearings in the level virtual camera."""
    pts = np.asarray(points, dtype=float)
    bearings = np.column_stack([pts, np.ones(len(pts))])
    turn = camera_from_body @ leveling_rotation(gravity_dir_flu) @ camera_from_body.T
    virtual = bearings @ turn.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = virtual[:, :2] / virtual[:, 2:3]
    out[virtual[:, 2] <= 1e-9] = np.nan
    return out


def level_jacobian(virtual_jacobian: np.ndarray, gravity_dir_flu: np.ndarray) -> np.ndarray:
    """Body Jacobian (4, 6) of the virtual features: their translational columns, and for rotation
    only the heading: a body rate ``w`` turns the heading at ``-y . w`` (rad/s)."""
    P = np.array(virtual_jacobian, dtype=float, copy=True)
    P[:, 3:6] = np.outer(P[:, 5], -np.asarray(gravity_dir_flu, dtype=float))
    return P


class FeatureRateFilter:
    """Alpha-beta filter per feature: estimates (value, rate) from frames at irregular stamps."""

    def __init__(self, alpha: float, beta: float, size: int = 4):
        self.alpha, self.beta = alpha, beta
        self.value: np.ndarray | None = None
        self.rate = np.zeros(size)
        self.stamp_s: float | None = None

    def reset(self) -> None:
        self.value, self.stamp_s = None, None
        self.rate[:] = 0.0

    def update(self, measurement: np.ndarray, stamp_s: float) -> np.ndarray:
        """Fold in one frame's features; returns the rate estimate (units of the features per s)."""
        z = np.asarray(measurement, dtype=float)
        if self.value is None or self.stamp_s is None or not stamp_s > self.stamp_s or stamp_s - self.stamp_s > 1.0:
            self.value, self.stamp_s = z.copy(), stamp_s
            self.rate[:] = 0.0
            return self.rate.copy()
        dt = stamp_s - self.stamp_s
        predicted = self.value + dt * self.rate
        residual = z - predicted
        residual[3] = (residual[3] + 0.5 * math.pi) % math.pi - 0.5 * math.pi  # alpha is defined modulo pi
        self.value = predicted + self.alpha * residual
        self.rate = self.rate + (self.beta / dt) * residual
        self.stamp_s = stamp_s
        return self.rate.copy()


def damped_features(s: np.ndarray, rate: np.ndarray, settings: LevelSettings) -> np.ndarray:
    """``s + tau * ds/dt`` for x_n, y_n (tau_lateral_s) and a_n (tau_vertical_s); alpha unchanged."""
    tau = np.array([settings.tau_lateral_s, settings.tau_lateral_s, settings.tau_vertical_s, 0.0])
    return np.asarray(s, dtype=float) + tau * np.asarray(rate, dtype=float)


def level_height(points: np.ndarray, gravity_dir_flu: np.ndarray, z_star_m: float, a_star: float) -> float:
    """``a_n`` (m) of the gravity-aligned view alone: the height of the camera above the landmark
    plane, without the Jacobian :func:`level_features` also builds. Raises ``DegeneratePointSet``."""
    return float(features_from_moments(Moments.from_points(gravity_aligned_points(points, gravity_dir_flu)), z_star_m, a_star)[2])


def level_features(points: np.ndarray, gravity_dir_flu: np.ndarray, z_star_m: float, a_star: float,
                   camera_offset_flu_m: np.ndarray = np.zeros(3)) -> tuple[np.ndarray, np.ndarray]:
    """Features (4,) and body Jacobian (4, 6) of the gravity-aligned virtual camera from real
    normalized points (N, 2); pass the Jacobian through :func:`level_jacobian` with the gravity
    direction of the control step. Raises ``DegeneratePointSet`` like ``point_features``."""
    virtual = gravity_aligned_points(points, gravity_dir_flu)
    m = Moments.from_points(virtual)
    offset = leveling_rotation(gravity_dir_flu) @ np.asarray(camera_offset_flu_m, dtype=float)
    P = body_jacobian(interaction_from_moments(m, z_star_m, a_star), offset)
    return features_from_moments(m, z_star_m, a_star), P
