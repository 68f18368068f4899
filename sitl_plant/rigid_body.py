"""Quadrotor rigid body with quadratic drag (paper eqs. 12, 66), quaternion attitude.

State frames: position and velocity in the world frame (x, y level, z up; m,
m/s), attitude ``q = (w, x, y, z)`` body FLU -> world, body rate ``omega`` in
body FLU (rad/s). Inputs: collective thrust along +z body (N) and body torque
(N m, FLU).

Drag (eq. 66), applied in the body frame, component by component::

    b1 = d1 |v_b| v_b   (N, d1 in kg/m)         b2 = d2 |omega| omega   (N m, d2 in kg m^2)

The rotational drag is stiff (d2 = 0.5 with I = 1.2e-3 kg m^2: an explicit
Euler step of 1 ms diverges above ~2.4 rad/s), so both drags are integrated
*implicitly*: ``u + (h d / I) |u| u = c`` is solved in closed form for each axis,
which is unconditionally stable and only ever removes energy. Rigid-body terms
(thrust, gravity, gyroscopic torque) are explicit; position uses the
trapezoidal rule and attitude the exponential map of the mean rate, so free
fall and a constant-torque spin-up are integrated exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.frames import quat_integrate, quat_to_matrix

__all__ = ["RigidBodyParams", "RigidBodyState", "step", "specific_force", "energy"]


@dataclass(frozen=True)
class RigidBodyParams:
    """Mass (kg), diagonal inertia (kg m^2, FLU), drag d1 (kg/m), d2 (kg m^2), gravity (m/s^2)."""

    mass_kg: float = 0.90
    inertia_kg_m2: tuple[float, float, float] = (1.2e-3, 1.2e-3, 2.0e-3)
    d1_kg_m: float = 10.0
    d2_kg_m2: float = 0.5
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        if not self.mass_kg > 0 or min(self.inertia_kg_m2) <= 0:
            raise ValueError("mass and inertia must be > 0")
        if self.d1_kg_m < 0 or self.d2_kg_m2 < 0:
            raise ValueError("drag coefficients must be >= 0")


@dataclass(frozen=True)
class RigidBodyState:
    """Position (m, world z-up), velocity (m/s, world), attitude (w, x, y, z), rate (rad/s, FLU)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    quat: np.ndarray
    omega_rad_s: np.ndarray

    @classmethod
    def at_rest(cls, position_m, quat=(1.0, 0.0, 0.0, 0.0)) -> "RigidBodyState":
        return cls(
            np.asarray(position_m, dtype=float),
            np.zeros(3),
            np.asarray(quat, dtype=float),
            np.zeros(3),
        )


def _implicit_quadratic_drag(c: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Solve ``u + beta |u| u = c`` per component (beta >= 0): implicit Euler of quadratic drag."""
    mag = np.abs(c)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(beta > 0, (np.sqrt(1.0 + 4.0 * beta * mag) - 1.0) / (2.0 * beta), mag)
    return np.sign(c) * u


def step(
    state: RigidBodyState,
    params: RigidBodyParams,
    thrust_n: float,
    torque_nm: np.ndarray,
    dt_s: float,
) -> RigidBodyState:
    """Advance ``state`` by ``dt_s`` under constant thrust (N) and torque (N m, FLU)."""
    R = quat_to_matrix(state.quat)
    m = params.mass_kg
    inertia = np.asarray(params.inertia_kg_m2)

    accel_world = R[:, 2] * (thrust_n / m)
    accel_world[2] -= params.gravity_m_s2
    v_pred_body = R.T @ (state.velocity_m_s + dt_s * accel_world)
    v_body = _implicit_quadratic_drag(v_pred_body, np.full(3, dt_s * params.d1_kg_m / m))
    velocity = R @ v_body
    position = state.position_m + 0.5 * dt_s * (state.velocity_m_s + velocity)

    w = state.omega_rad_s
    iw = inertia * w
    gyro = np.array([w[1] * iw[2] - w[2] * iw[1], w[2] * iw[0] - w[0] * iw[2], w[0] * iw[1] - w[1] * iw[0]])
    w_pred = w + dt_s * (np.asarray(torque_nm, dtype=float) - gyro) / inertia
    omega = _implicit_quadratic_drag(w_pred, dt_s * params.d2_kg_m2 / inertia)
    quat = quat_integrate(state.quat, 0.5 * (w + omega), dt_s)
    return RigidBodyState(position, velocity, quat, omega)


def specific_force(
    before: RigidBodyState, after: RigidBodyState, params: RigidBodyParams, dt_s: float
) -> np.ndarray:
    """Accelerometer specific force (m/s^2, body FLU of ``after``) over one step: R^T (a - g)."""
    accel = (after.velocity_m_s - before.velocity_m_s) / dt_s
    accel[2] += params.gravity_m_s2
    return quat_to_matrix(after.quat).T @ accel


def energy(state: RigidBodyState, params: RigidBodyParams) -> float:
    """Kinetic + potential energy (J), potential zero at z = 0."""
    v, w = state.velocity_m_s, state.omega_rad_s
    kinetic = 0.5 * params.mass_kg * float(v @ v) + 0.5 * float(np.asarray(params.inertia_kg_m2) @ (w * w))
    return kinetic + params.mass_kg * params.gravity_m_s2 * float(state.position_m[2])
