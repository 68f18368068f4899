"""Wind: a constant vector plus Dryden turbulence, the air velocity the drag model acts against.

The air moves at ``mean_m_s + gust`` (m/s, world ENU). The gust has three components along the
mean wind's axes (u along it, v across it, w up). Each is white noise shaped by the Dryden filter
of MIL-F-8785C / MIL-HDBK-1797. The turbulence is frozen and carried past the vehicle at the mean
wind speed ``V`` (Taylor's hypothesis: a hovering vehicle's airspeed is the wind's)::

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2     (w alike)

``sigma`` (m/s) is each component's standard deviation and ``L`` (m) its scale length. The filters
run on the plant's step as state-space systems, discretized exactly (zero-order hold of the white
noise, a matrix exponential, no numerical integration), so the variance and the correlation
length do not depend on the step. The noise is seeded: a case gives the same gusts every run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["WindSettings", "Wind", "dryden_state_space", "discretize"]


@dataclass(frozen=True)
class WindSettings:
    """``mean_m_s`` (world ENU, m/s); turbulence intensities ``sigma_m_s`` (u, v, w; m/s) and scale
    lengths ``length_m`` (u, v, w; m); all-zero sigmas: no turbulence. ``seed`` offsets the case's."""

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    length_m: tuple[float, float, float] = (60.0, 30.0, 5.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.mean_m_s) != 3 or len(self.sigma_m_s) != 3 or len(self.length_m) != 3:
            raise ValueError("mean_m_s, sigma_m_s and length_m take 3 values each")
        if not all(math.isfinite(v) and abs(v) <= 30 for v in self.mean_m_s):
            raise ValueError("mean_m_s must be finite and within 30 m/s")
        if not all(math.isfinite(v) and 0 <= v <= 10 for v in self.sigma_m_s):
            raise ValueError("sigma_m_s must be in 0-10 m/s")
        if not all(math.isfinite(v) and v > 0 for v in self.length_m):
            raise ValueError("length_m must be > 0")
        if any(self.sigma_m_s) and math.hypot(*self.mean_m_s) < 0.5:
            raise ValueError("turbulence is carried by the mean wind (Taylor): give a mean wind of at least 0.5 m/s")

    @property
    def turbulent(self) -> bool:
        return any(self.sigma_m_s)


def dryden_state_space(sigma: float, length_m: float, speed_m_s: float, longitudinal: bool):
    """(A, B, C) of one Dryden filter: x' = A x + B n, gust = C x, with n unit white noise
    (E n(t) n(t + s) = delta(s)). The printed gains are for the one-sided spectrum, whose integral
    over [0, inf) is sigma^2; hence the sqrt(pi)."""
    tau = length_m / speed_m_s
    if longitudinal:
        gain = sigma * math.sqrt(2.0 * length_m / (math.pi * speed_m_s)) * math.sqrt(math.pi)
        return np.array([[-1.0 / tau]]), np.array([[1.0]]), np.array([[gain / tau]])
    # (1 + sqrt(3) tau s) / (1 + tau s)^2 in controllable canonical form
    gain = sigma * math.sqrt(length_m / (math.pi * speed_m_s)) * math.sqrt(math.pi)
    A = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    B = np.array([[0.0], [1.0]])
    C = gain / tau**2 * np.array([[1.0, math.sqrt(3.0) * tau]])
    return A, B, C


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = float(np.abs(M).sum(axis=1).max())
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    S = M / 2.0**squarings
    E, term = np.eye(len(M)), np.eye(len(M))
    for k in range(1, 20):
        term = term @ S / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def discretize(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, L): x_{k+1} = Phi x_k + L z_k, z_k ~ N(0, I), the exact discretization of x' = A x + B n
    (n unit white noise): Phi = e^{A dt}, L L^T = int_0^dt e^{A t} B B^T e^{A^T t} dt (Van Loan)."""
    n = len(A)
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    E = _expm(M * dt_s)
    phi = E[n:, n:].T
    Q = phi @ E[:n, n:]
    Q = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Q)
    return phi, V * np.sqrt(np.clip(w, 0.0, None))


class _Filter:
    """One discretized Dryden filter, in plain floats (it runs every physics step)."""

    def __init__(self, phi: np.ndarray, L: np.ndarray, C: np.ndarray, x0: np.ndarray):
        self.phi = [list(map(float, row)) for row in phi]
        self.L = [list(map(float, row)) for row in L]
        self.C = [float(v) for v in C.reshape(-1)]
        self.x = [float(v) for v in x0]

    def step(self, z0: float, z1: float) -> float:
        """Advance by one update with unit normal draws ``z0``, ``z1`` (the second unused by a
        one-state filter); the gust (m/s)."""
        (p, L) = self.phi, self.L
        if len(self.x) == 1:
            self.x = [p[0][0] * self.x[0] + L[0][0] * z0]
            return self.C[0] * self.x[0]
        x0, x1 = self.x
        self.x = [p[0][0] * x0 + p[0][1] * x1 + L[0][0] * z0 + L[0][1] * z1,
                  p[1][0] * x0 + p[1][1] * x1 + L[1][0] * z0 + L[1][1] * z1]
        return self.C[0] * self.x[0] + self.C[1] * self.x[1]


class Wind:
    """The air velocity (m/s, world ENU) at each plant step. The gusts are updated every
    ``update_period_s`` (exactly discretized at that period, held between): the shortest
    correlation time, ``L_w / V``, is seconds."""

    _BLOCK = 4096

    def __init__(self, settings: WindSettings, dt_s: float, seed: int = 0, update_period_s: float = 0.01):
        self.settings = settings
        self._every = max(1, int(round(update_period_s / dt_s)))
        self._count = 0
        dt_s = self._every * dt_s
        self.mean = tuple(float(v) for v in settings.mean_m_s)
        self.velocity_m_s = self.mean
        self._filters: list[_Filter] = []
        if not settings.turbulent:
            return
        mean = np.asarray(self.mean)
        speed = float(np.linalg.norm(mean))
        along = mean / speed
        across = np.cross((0.0, 0.0, 1.0), along)
        across = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-9 else np.array([0.0, 1.0, 0.0])
        up = np.cross(along, across)
        self._axes = [tuple(map(float, axis)) for axis in (along, across, up)]  # world components of u, v, w
        self._rng = np.random.default_rng((seed, settings.seed, 0x57A1D))
        for i, (sigma, length) in enumerate(zip(settings.sigma_m_s, settings.length_m)):
            A, B, C = dryden_state_space(sigma, length, speed, longitudinal=i == 0)
            phi, L = discretize(A, B, dt_s)
            self._filters.append(_Filter(phi, L, C, self._stationary_draw(phi, L)))  # stationary from the start
        self._draws = np.empty((0, 5))
        self._next = 0

    def _stationary_draw(self, phi: np.ndarray, L: np.ndarray) -> np.ndarray:
        P = L @ L.T
        for _ in range(60):  # P = phi P phi^T + L L^T by doubling
            P, phi = P + phi @ P @ phi.T, phi @ phi
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        return (V * np.sqrt(np.clip(w, 0.0, None))) @ self._rng.standard_normal(len(P))

    def advance(self) -> tuple[float, float, float]:
        """The air velocity over the next step (m/s, world ENU)."""
        if not self._filters:
            return self.velocity_m_s
        self._count += 1
        if self._count < self._every:
            return self.velocity_m_s
        self._count = 0
        if self._next == len(self._draws):
            self._draws, self._next = self._rng.standard_normal((self._BLOCK, 5)).tolist(), 0
        z = self._draws[self._next]
        self._next += 1
        gu = self._filters[0].step(z[0], 0.0)
        gv = self._filters[1].step(z[1], z[2])
        gw = self._filters[2].step(z[3], z[4])
        (ux, uy, uz), (vx, vy, vz), (wx, wy, wz) = self._axes
        mx, my, mz = self.mean
        self.velocity_m_s = (mx + gu * ux + gv * vx + gw * wx, my + gu * uy + gv * vy + gw * wy, mz + gu * uz + gv * vz + gw * wz)
        return self.velocity_m_s
