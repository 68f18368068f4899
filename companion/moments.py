"""Perspective image moments of a point set and their interaction matrix.

Inputs are *normalized* image points ``(x, y) = (X_c / Z_c, Y_c / Z_c)`` in the
camera frame (x forward = body x, y = body right, z = optical axis, down when
level; the camera frame has the axes of body FRD).

Features (Tahri & Chaumette 2005, used by Ozawa & Chaumette eq. 21, 28)::

    s = [x_n, y_n, a_n, alpha]
    a_n = Z* sqrt(a* / a),  x_n = a_n x_g,  y_n = a_n y_g,
    alpha = 1/2 atan2(2 mu11, mu20 - mu02)

with ``a = mu20 + mu02`` and ``mu_ij`` centred moment *sums* (not averages).
``Z*`` (m) and ``a*`` (the value of ``a`` in the desired view) scale ``a_n`` so
that it equals the depth (m) of a plane parallel to the image plane.

Deviations from the printed paper (checked by finite differences, see
``tests/companion/test_moments.py``, which also checks a worked reference example):

* ``alpha_wx`` / ``alpha_wy`` use beta = 2, gamma = 1 (point sums). The paper's
  beta = 4, gamma = 2 are the dense-region values and are twice too large here.
* The paper's ``alpha_wy`` drops a factor ``y_g`` in its last term; it is restored.
* ``alpha_wx``'s last bracket is ``mu20 + mu02`` (the paper prints a minus).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DegeneratePointSet",
    "Moments",
    "point_features",
    "point_interaction_matrix",
    "features_from_moments",
    "interaction_from_moments",
    "wrap_alpha",
]

_REL_EPS = 1e-12


class DegeneratePointSet(ValueError):
    """The points cannot define the four moment features."""


@dataclass(frozen=True)
class Moments:
    """Centred moment sums of ``n`` normalized image points (unitless)."""

    n: int
    xg: float
    yg: float
    mu20: float
    mu02: float
    mu11: float
    mu30: float
    mu03: float
    mu21: float
    mu12: float

    @property
    def a(self) -> float:
        """``mu20 + mu02``: the spread of the points, ~ 1 / depth^2."""
        return self.mu20 + self.mu02

    @classmethod
    def from_points(cls, points: np.ndarray) -> "Moments":
        """Moments of ``points`` (N, 2), N >= 3; raises ``DegeneratePointSet`` (a ValueError).

        Rejected: fewer than 3 points, NaN/inf, coincident or collinear points
        (zero area), and isotropic sets such as a square, whose orientation
        ``alpha`` is undefined.
        """
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise DegeneratePointSet(f"points must have shape (N, 2), got {pts.shape}")
        n = pts.shape[0]
        if n < 3:
            raise DegeneratePointSet(f"need at least 3 points, got {n}")
        rows = pts.tolist()  # plain floats: a dozen numpy reductions over a handful of points cost more
        xs, ys = [r[0] for r in rows], [r[1] for r in rows]
        if not all(map(math.isfinite, xs + ys)):
            raise DegeneratePointSet("points contain NaN or inf")
        xg, yg = sum(xs) / n, sum(ys) / n
        dx, dy = [x - xg for x in xs], [y - yg for y in ys]
        dx2, dy2 = [v * v for v in dx], [v * v for v in dy]
        mu20, mu02, mu11 = sum(dx2), sum(dy2), sum(a * b for a, b in zip(dx, dy))
        a = mu20 + mu02
        scale = a * a
        if a <= 1e-300 or mu20 * mu02 - mu11 * mu11 <= _REL_EPS * scale:
            raise DegeneratePointSet("point set has zero area (coincident or collinear points)")
        if (mu20 - mu02) ** 2 + 4 * mu11 * mu11 <= _REL_EPS * scale:
            raise DegeneratePointSet(
                "point set is isotropic (e.g. a square): its orientation alpha is undefined"
            )
        return cls(
            n=n,
            xg=xg,
            yg=yg,
            mu20=mu20,
            mu02=mu02,
            mu11=mu11,
            mu30=sum(a2 * a for a2, a in zip(dx2, dx)),
            mu03=sum(b2 * b for b2, b in zip(dy2, dy)),
            mu21=sum(a2 * b for a2, b in zip(dx2, dy)),
            mu12=sum(a * b2 for a, b2 in zip(dx, dy2)),
        )


def wrap_alpha(delta_rad: float) -> float:
    """Wrap an orientation difference to (-pi/2, pi/2]: alpha is defined modulo pi."""
    wrapped = (delta_rad + 0.5 * math.pi) % math.pi - 0.5 * math.pi
    return 0.5 * math.pi if wrapped == -0.5 * math.pi else wrapped


def features_from_moments(m: Moments, z_star: float, a_star: float) -> np.ndarray:
    """``[x_n, y_n, a_n, alpha]`` (m, m, m, rad) from precomputed moments."""
    a_n = z_star * math.sqrt(a_star / m.a)
    alpha = 0.5 * math.atan2(2 * m.mu11, m.mu20 - m.mu02)
    return np.array([a_n * m.xg, a_n * m.yg, a_n, alpha])


def interaction_from_moments(m: Moments, z_star: float, a_star: float) -> np.ndarray:
    """Camera-frame interaction matrix (4, 6) of ``[x_n, y_n, a_n, alpha]``.

    Columns are the camera twist ``(v_x, v_y, v_z, w_x, w_y, w_z)`` in m/s and
    rad/s, camera frame. Exact for points on a plane parallel to the image plane
    when ``a_n`` equals the plane's depth.
    """
    a_n = z_star * math.sqrt(a_star / m.a)
    xg, yg, a = m.xg, m.yg, m.a
    mu20, mu02, mu11 = m.mu20, m.mu02, m.mu11
    mu30, mu03, mu21, mu12 = m.mu30, m.mu03, m.mu21, m.mu12
    n20, n02, n11 = mu20 / m.n, mu02 / m.n, mu11 / m.n
    x_n, y_n = a_n * xg, a_n * yg

    e31 = yg + (yg * mu02 + xg * mu11 + mu21 + mu03) / a
    e32 = xg + (xg * mu20 + yg * mu11 + mu12 + mu30) / a
    e11 = n11 + xg * (yg - e31)
    e12 = n20 + xg * (xg - e32)
    e21 = n02 + yg * (yg - e31)
    e22 = n11 + yg * (xg - e32)

    beta, gamma = 2.0, 1.0
    d = (mu20 - mu02) ** 2 + 4 * mu11 * mu11
    alpha_wx = (
        beta * (mu12 * (mu20 - mu02) + mu11 * (mu03 - mu21))
        + gamma * xg * (mu02 * (mu20 - mu02) - 2 * mu11 * mu11)
        + gamma * yg * mu11 * (mu20 + mu02)
    ) / d
    alpha_wy = (
        beta * (mu21 * (mu02 - mu20) + mu11 * (mu30 - mu12))
        + gamma * xg * mu11 * (mu20 + mu02)
        + gamma * yg * (mu20 * (mu02 - mu20) - 2 * mu11 * mu11)
    ) / d

    return np.array(
        [
            [-1.0, 0.0, 0.0, a_n * e11, -a_n * (1 + e12), y_n],
            [0.0, -1.0, 0.0, a_n * (1 + e21), -a_n * e22, -x_n],
            [0.0, 0.0, -1.0, -a_n * e31, a_n * e32, 0.0],
            [0.0, 0.0, 0.0, alpha_wx, alpha_wy, -1.0],
        ]
    )


def point_features(points: np.ndarray, z_star: float, a_star: float) -> np.ndarray:
    """Features ``[x_n, y_n, a_n, alpha]`` (m, m, m, rad) of normalized points (N, 2).

    Raises ``ValueError`` (``DegeneratePointSet``) for fewer than 3 points,
    NaN/inf, or a degenerate set.

    >>> pts = np.array([[0.10, 0.07], [-0.05, 0.11], [-0.12, -0.04], [0.08, -0.09]])
    >>> np.round(point_features(pts, 1.0, 0.2374), 6)
    array([ 0.005   ,  0.025   ,  2.      , -0.138691])
    """
    return features_from_moments(Moments.from_points(points), z_star, a_star)


def point_interaction_matrix(points: np.ndarray, z_star: float, a_star: float) -> np.ndarray:
    """Camera-frame interaction matrix (4, 6) of :func:`point_features`; see
    :func:`interaction_from_moments`."""
    return interaction_from_moments(Moments.from_points(points), z_star, a_star)
