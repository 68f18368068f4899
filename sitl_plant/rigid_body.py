"""Quadrotor rigid body with quadratic drag (paper eqs. 12, 66), quaternion attitude.

State frames: position and velocity in the world frame (x, y level, z up; m,
m/s), attitude ``q = (w, x, y, z)`` body FLU -> world, body rate ``omega`` in
body FLU (rad/s). Inputs: collective thrust along +z body (N) and body torque
(N m, FLU).

Drag (eq. 66), applied in the body frame, component by component::

    b1 = d1 |v_b| v_b   (N, d1 in kg/m)         b2 = d2 |omega| omega   (N m, d2 in kg m^2)

with ``v_b`` the velocity relative to the air: the body-frame components of ``v - wind``
(``wind`` in the world frame, m/s; :mod:`sitl_plant.wind`).

The rotational drag is stiff (d2 = 0.5 with I = 1.2e-3 kg m^2: an explicit
Euler step of 1 ms diverges above ~2.4 rad/s), so both drags are integrated
*implicitly*: ``u + (h d / I) |u| u = c`` is solved in closed form for each axis,
which is unconditionally stable and only ever removes energy. Rigid-body terms
(thrust, gravity, gyroscopic torque) are explicit; position uses the
trapezoidal rule and attitude the exponential map of the mean rate, so free
fall and a constant-torque spin-up are integrated exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import floats, turned

__all__ = ["RigidBodyParams", "RigidBodyState", "step", "step_floats", "specific_force", "specific_force_floats", "energy"]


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

    def floats(self) -> tuple[float, ...]:
        """The 13 entries as plain floats: position, velocity, quat, omega (the fields' frames)."""
        return (*self.position_m.tolist(), *self.velocity_m_s.tolist(), *self.quat.tolist(), *self.omega_rad_s.tolist())

    @classmethod
    def from_floats(cls, s: tuple[float, ...]) -> "RigidBodyState":
        """The state of 13 floats as :meth:`floats` orders them."""
        return cls(np.array(s[0:3]), np.array(s[3:6]), np.array(s[6:10]), np.array(s[10:13]))

    @classmethod
    def at_rest(cls, position_m, quat=(1.0, 0.0, 0.0, 0.0)) -> "RigidBodyState":
        return cls(
            np.asarray(position_m, dtype=float),
            np.zeros(3),
            np.asarray(quat, dtype=float),
            np.zeros(3),
        )


def _implicit_quadratic_drag(cx: float, cy: float, cz: float, bx: float, by: float, bz: float) -> tuple[float, float, float]:
    """Solve ``u + beta |u| u = c`` per axis (``beta`` = (bx, by, bz) >= 0): implicit Euler of quadratic drag."""
    return (cx if bx <= 0.0 else math.copysign((math.sqrt(1.0 + 4.0 * bx * abs(cx)) - 1.0) / (2.0 * bx), cx),
            cy if by <= 0.0 else math.copysign((math.sqrt(1.0 + 4.0 * by * abs(cy)) - 1.0) / (2.0 * by), cy),
            cz if bz <= 0.0 else math.copysign((math.sqrt(1.0 + 4.0 * bz * abs(cz)) - 1.0) / (2.0 * bz), cz))


def _rotation(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """Row-major entries of R(q) (body FLU -> world) of a unit quaternion's floats: plain arithmetic
    beats 3x3 numpy here."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def step(
    state: RigidBodyState,
    params: RigidBodyParams,
    thrust_n: float,
    torque_nm: np.ndarray,
    dt_s: float,
    wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> RigidBodyState:
    """Advance ``state`` by ``dt_s`` under constant thrust (N) and torque (N m, FLU), in air moving
    at ``wind_m_s`` (world, m/s): :func:`step_floats` on the state's floats."""
    return RigidBodyState.from_floats(step_floats(state.floats(), params, thrust_n, floats(torque_nm), dt_s, wind_m_s))


def step_floats(
    s: tuple[float, ...],
    params: RigidBodyParams,
    thrust_n: float,
    torque_nm,
    dt_s: float,
    wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[float, ...]:
    """:func:`step` on the 13 floats of :meth:`RigidBodyState.floats` (torque: 3 floats, N m FLU).
    Plain-float arithmetic throughout, as the plant steps it at 1 kHz (numpy on 3-vectors costs
    more than the arithmetic); ``tests/sitl_plant/test_rigid_body.py`` checks it against a numpy
    reference of the same scheme."""
    x, y, z, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation(qw, qx, qy, qz)
    m, g = params.mass_kg, params.gravity_m_s2
    a = thrust_n / m
    # predicted velocity relative to the air, into the body frame, implicit drag there, back to
    # the world and the ground
    ax_, ay_, az_ = wind_m_s
    px, py, pz = vx + dt_s * r02 * a - ax_, vy + dt_s * r12 * a - ay_, vz + dt_s * (r22 * a - g) - az_
    beta = dt_s * params.d1_kg_m / m
    ux, uy, uz = _implicit_quadratic_drag(r00 * px + r10 * py + r20 * pz, r01 * px + r11 * py + r21 * pz,
                                          r02 * px + r12 * py + r22 * pz, beta, beta, beta)
    nvx = r00 * ux + r01 * uy + r02 * uz + ax_
    nvy = r10 * ux + r11 * uy + r12 * uz + ay_
    nvz = r20 * ux + r21 * uy + r22 * uz + az_
    h = 0.5 * dt_s

    ix, iy, iz = params.inertia_kg_m2
    tx, ty, tz = torque_nm
    # w x (I w), the gyroscopic torque; then implicit rotational drag per axis
    gx, gy, gz = wy * iz * wz - wz * iy * wy, wz * ix * wx - wx * iz * wz, wx * iy * wy - wy * ix * wx
    d2 = dt_s * params.d2_kg_m2
    nwx, nwy, nwz = _implicit_quadratic_drag(wx + dt_s * (tx - gx) / ix, wy + dt_s * (ty - gy) / iy, wz + dt_s * (tz - gz) / iz,
                                             d2 / ix, d2 / iy, d2 / iz)
    return (x + h * (vx + nvx), y + h * (vy + nvy), z + h * (vz + nvz), nvx, nvy, nvz,
            *turned(qw, qx, qy, qz, 0.5 * (wx + nwx), 0.5 * (wy + nwy), 0.5 * (wz + nwz), dt_s), nwx, nwy, nwz)


def specific_force(
    before: RigidBodyState, after: RigidBodyState, params: RigidBodyParams, dt_s: float
) -> np.ndarray:
    """Accelerometer specific force (m/s^2, body FLU of ``after``) over one step: R^T (a - g)."""
    return np.array(specific_force_floats(before.floats(), after.floats(), params.gravity_m_s2, dt_s))


def specific_force_floats(before: tuple[float, ...], after: tuple[float, ...], gravity_m_s2: float,
                          dt_s: float) -> tuple[float, float, float]:
    """:func:`specific_force` on the 13 floats of two states."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation(*after[6:10])
    ax, ay, az = (after[3] - before[3]) / dt_s, (after[4] - before[4]) / dt_s, (after[5] - before[5]) / dt_s + gravity_m_s2
    return r00 * ax + r10 * ay + r20 * az, r01 * ax + r11 * ay + r21 * az, r02 * ax + r12 * ay + r22 * az


def energy(state: RigidBodyState, params: RigidBodyParams) -> float:
    """Kinetic + potential energy (J), potential zero at z = 0."""
    v, w = state.velocity_m_s, state.omega_rad_s
    kinetic = 0.5 * params.mass_kg * float(v @ v) + 0.5 * float(np.asarray(params.inertia_kg_m2) @ (w * w))
    return kinetic + params.mass_kg * params.gravity_m_s2 * float(state.position_m[2])
