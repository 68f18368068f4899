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

Two optional additions, for a vehicle that is not the paper's ideal one:

3. **Integral action** (``integral_lateral_1_s``, ``integral_vertical_1_s``: ``k_i``): the error
   becomes ``ds + tau ds/dt + k_i int ds dt``, so a constant force (an attitude-estimate bias
   tilting the thrust, a steady wind, a thrust-model error) leaves no steady offset. The integral
   integrates only near the goal and nearly at rest (within ``integral_zone_m``, moving slower
   than half of it per second: the transient of a far start is the spring's job, not the
   integral's), is bounded (``integral_limit_m``), is frozen in a channel while that channel's
   spring is saturated (conditional integration: no wind-up), and is cleared whenever the target
   is lost.
4. **A bounded spring** (``max_tilt_rad``, ``max_vertical_error_m``): the lateral error vector is
   scaled to at most ``k tan(max_tilt) / (m g)``, which is the tilt limit through eq. 56's torque
   balance, and the vertical error is clipped (to a quarter of the lateral bound while the
   lateral one acts: far off to the side it descends slowly, so the landmarks stay in view), so a
   far start cannot ask for more tilt or thrust than the rotors give. The result is a saturated
   PD(I) on each translation, which is globally stable on a double integrator
   (``docs/level-mode.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import floats
from companion.jacobian import body_jacobian
from companion.moments import Moments, features_from_moments, interaction_from_moments

__all__ = ["LevelSettings", "leveling_rotation", "gravity_aligned_points", "level_jacobian", "level_features",
           "FeatureRateFilter", "damped_features", "ErrorIntegral", "bounded_error", "lateral_error_limit_m"]


@dataclass(frozen=True)
class LevelSettings:
    """``enabled`` selects the level mode; damping times (s); alpha-beta filter gains (0-1, 0-2);
    integral gains (1/s, 0 = none) and the integral's bound (m of feature error); the spring's
    bounds: the tilt it may ask for (rad) and the vertical error it may act on (m); 0 = unbounded."""

    enabled: bool = False
    tau_lateral_s: float = 0.8
    tau_vertical_s: float = 1.5
    rate_alpha: float = 0.5
    rate_beta: float = 0.2
    integral_lateral_1_s: float = 0.0
    integral_vertical_1_s: float = 0.0
    integral_limit_m: float = 0.5
    integral_zone_m: float = 0.25
    max_tilt_rad: float = 0.0
    max_vertical_error_m: float = 0.0

    def __post_init__(self) -> None:
        if self.tau_lateral_s < 0 or self.tau_vertical_s < 0:
            raise ValueError("damping times must be >= 0")
        if min(self.integral_lateral_1_s, self.integral_vertical_1_s, self.integral_limit_m, self.integral_zone_m) < 0:
            raise ValueError("integral gains, integral_limit_m and integral_zone_m must be >= 0")
        if not (0 <= self.max_tilt_rad < 1.4 and self.max_vertical_error_m >= 0):
            raise ValueError("max_tilt_rad must be in [0, 1.4) rad and max_vertical_error_m >= 0")
        if not (0 < self.rate_alpha <= 1 and 0 < self.rate_beta < 4 - 2 * self.rate_alpha):
            raise ValueError("alpha-beta filter needs 0 < alpha <= 1 and 0 < beta < 4 - 2 alpha (stability)")


def _leveling_entries(gravity_dir_flu) -> tuple[float, ...]:
    """Row-major entries of :func:`leveling_rotation`, in plain floats (3x3 numpy costs more here).

    Rodrigues' formula about ``k = y x (0, 0, -1) / s`` (so ``k_z = 0``), ``s = |y x (0, 0, -1)|``,
    ``c = -y_z``: ``R_t = I + s [k]x + (1 - c) [k]x^2``."""
    yx, yy, yz = floats(gravity_dir_flu)
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    s = math.sqrt(yy * yy + yx * yx)
    c = -yz
    if s < 1e-12:
        if c > 0:
            return (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        return (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)  # upside down: turn half way about x
    kx, ky, h = -yy / s, yx / s, 1.0 - c
    return (1.0 - h * ky * ky, h * kx * ky, s * ky,
            h * kx * ky, 1.0 - h * kx * kx, -s * kx,
            -s * ky, s * kx, 1.0 - h * (kx * kx + ky * ky))


def leveling_rotation(gravity_dir_flu: np.ndarray) -> np.ndarray:
    """``R_t`` (3, 3): the smallest rotation with ``R_t @ y = (0, 0, -1)`` (removes roll and pitch)."""
    return np.array(_leveling_entries(gravity_dir_flu)).reshape(3, 3)


def gravity_aligned_points(points: np.ndarray, gravity_dir_flu: np.ndarray) -> np.ndarray:
    """Normalized points (N, 2) of the real camera -> the same bearings in the level virtual camera
    (NaN where a bearing points above the virtual camera's horizon). The camera axes are the body
    FRD axes (:data:`~ibvs_common.frames.CAMERA_FROM_BODY`), so the virtual camera turns the bearings
    by ``C R_t C^T`` with ``C = diag(1, -1, -1)``; plain floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _leveling_entries(gravity_dir_flu)
    out = []
    for x, y in np.asarray(points, dtype=float).tolist():
        vx, vy, vz = r00 * x - r01 * y - r02, -r10 * x + r11 * y + r12, -r20 * x + r21 * y + r22
        out.append((vx / vz, vy / vz) if vz > 1e-9 else (math.nan, math.nan))
    return np.array(out).reshape(-1, 2)


def level_jacobian(virtual_jacobian: np.ndarray, gravity_dir_flu: np.ndarray) -> np.ndarray:
    """Body Jacobian (4, 6) of the virtual features: their translational columns, and for rotation
    only the heading: a body rate ``w`` turns the heading at ``-y . w`` (rad/s)."""
    gx, gy, gz = floats(gravity_dir_flu)  # plain floats: the copy and np.outer cost 5 us a control step
    rows = virtual_jacobian.tolist() if isinstance(virtual_jacobian, np.ndarray) else virtual_jacobian
    return np.array([(a, b, c, -f * gx, -f * gy, -f * gz) for a, b, c, _, _, f in rows])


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


class ErrorIntegral:
    """``int (s - s*) dt`` (m s) of x_n, y_n and a_n over frames, bounded per channel to
    ``limit_m / k_i``; a channel is integrated only while its error is within ``zone_m`` (the
    lateral one as a vector), it moves slower than ``zone_m / 2`` per second and its spring was
    not saturated (no wind-up); a gap of more than 1 s between frames, or :meth:`reset`, clears it."""

    def __init__(self, settings: LevelSettings):
        self.gains = (settings.integral_lateral_1_s, settings.integral_lateral_1_s, settings.integral_vertical_1_s)
        self.limit_m = settings.integral_limit_m
        self.zone_m = settings.integral_zone_m
        self.value = [0.0, 0.0, 0.0]
        self.stamp_s: float | None = None

    @property
    def enabled(self) -> bool:
        return any(self.gains)

    def reset(self) -> None:
        self.value, self.stamp_s = [0.0, 0.0, 0.0], None

    def update(self, error: np.ndarray, stamp_s: float, saturated: tuple[bool, bool],
               rate: np.ndarray | None = None) -> np.ndarray:
        """Fold in one frame's error (4,; alpha ignored); ``saturated``: (lateral, vertical) springs
        at their bound on the last frame; ``rate`` (4,; m/s): the features' rates, a channel moving
        faster than ``zone_m`` per 2 s is still on its way in and is not integrated. Returns
        ``k_i * integral`` (4,; m; alpha 0)."""
        if self.stamp_s is not None and 0 < stamp_s - self.stamp_s <= 1.0:
            dt = stamp_s - self.stamp_s
            far = [math.hypot(float(error[0]), float(error[1])) > self.zone_m, abs(float(error[2])) > self.zone_m]
            if rate is not None:
                moving = 0.5 * self.zone_m
                far[0] = far[0] or math.hypot(float(rate[0]), float(rate[1])) > moving
                far[1] = far[1] or abs(float(rate[2])) > moving
            frozen_by_axis = (saturated[0] or far[0], saturated[0] or far[0], saturated[1] or far[1])
            for i, (k, frozen) in enumerate(zip(self.gains, frozen_by_axis)):
                if k > 0 and not frozen:
                    bound = self.limit_m / k
                    self.value[i] = min(bound, max(-bound, self.value[i] + float(error[i]) * dt))
        elif self.stamp_s is not None and stamp_s - self.stamp_s > 1.0:
            self.value = [0.0, 0.0, 0.0]
        self.stamp_s = stamp_s
        return np.array([k * v for k, v in zip(self.gains, self.value)] + [0.0])


def lateral_error_limit_m(max_tilt_rad: float, k_spring: tuple[float, float, float], mass_kg: float, gravity_m_s2: float) -> float:
    """The lateral feature error (m) at which eq. 56 in the level view asks for ``max_tilt_rad``:
    its torque balance at rest, ``k sin(tilt) = m g dx cos(tilt)`` (the weaker lateral spring)."""
    return min(k_spring[0], k_spring[1]) * math.tan(max_tilt_rad) / (mass_kg * gravity_m_s2)


_DESCENT_WHILE_FAR = 0.25


def bounded_error(error: np.ndarray, lateral_max_m: float, vertical_max_m: float) -> tuple[np.ndarray, tuple[bool, bool]]:
    """``error`` (4,) with its lateral part (x_n, y_n) scaled to a norm of at most ``lateral_max_m``
    and its vertical part (a_n) clipped to ``+-vertical_max_m`` (0: unbounded); and whether each
    bound acted."""
    out = np.array(error, dtype=float)
    lateral = math.hypot(out[0], out[1])
    lateral_hit = lateral_max_m > 0 and lateral > lateral_max_m
    if lateral_hit:
        out[:2] *= lateral_max_m / lateral
    if lateral_hit and vertical_max_m > 0:  # far off to the side: descend slowly, so the landmarks stay in view
        vertical_max_m = min(vertical_max_m, lateral_max_m * _DESCENT_WHILE_FAR)
    vertical_hit = vertical_max_m > 0 and abs(out[2]) > vertical_max_m
    if vertical_hit:
        out[2] = math.copysign(vertical_max_m, out[2])
    return out, (lateral_hit, vertical_hit)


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
