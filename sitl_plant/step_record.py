"""Ground truth at every physics step, for the run's logs: rows of floats, sent in batches.

One row per step k (the plant's state at t_k and what acted during the step
to t_{k+1}), the columns of :data:`FIELDS` (name, width) in order:
``time_s``; ``position_enu_m``, ``velocity_enu_m_s``, ``quat_enu_flu`` (w, x,
y, z: body FLU -> world ENU), ``omega_flu_rad_s``; ``commanded_thrust_n`` and
``commanded_torque_flu_nm`` (what the flight controller asked of the mixer),
``thrust_n`` and ``torque_flu_nm`` (what the rotors realised), ``saturated``
(1 if a rotor limit clipped the command), ``armed``, ``offboard``;
``setpoint_kind`` (0 none, 1 body rates, 2 attitude, 3 torque) and
``setpoint`` (5: rates FLU rad/s + thrust [0, 1] + NaN; attitude quaternion
ENU-FLU + thrust; normalized torque FLU + thrust + NaN).

On the wire (``<ns>/truth/steps``): a batch of rows as little-endian float64,
row-major, ``len(payload) / (8 * WIDTH)`` rows.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_common.frames import floats
from sitl_plant.flight_controller import AttitudeSetpoint, Mode, RateSetpoint, TorqueSetpoint
from sitl_plant.rigid_body import RigidBodyState

__all__ = ["FIELDS", "WIDTH", "step_row", "encode_rows", "decode_rows", "columns"]

FIELDS = (
    ("time_s", 1), ("position_enu_m", 3), ("velocity_enu_m_s", 3), ("quat_enu_flu", 4), ("omega_flu_rad_s", 3),
    ("commanded_thrust_n", 1), ("commanded_torque_flu_nm", 3), ("thrust_n", 1), ("torque_flu_nm", 3),
    ("saturated", 1), ("armed", 1), ("offboard", 1), ("setpoint_kind", 1), ("setpoint", 5),
)
WIDTH = sum(width for _, width in FIELDS)
_NAN = math.nan


def _setpoint(sp) -> tuple[float, ...]:
    if isinstance(sp, RateSetpoint):
        return (1.0, *floats(sp.rates_flu_rad_s), sp.thrust_norm, _NAN)
    if isinstance(sp, AttitudeSetpoint):
        return (2.0, *floats(sp.quat_enu_flu), sp.thrust_norm)
    if isinstance(sp, TorqueSetpoint):
        return (3.0, *floats(sp.torque_flu_norm), sp.thrust_norm, _NAN)
    return (0.0, _NAN, _NAN, _NAN, _NAN, _NAN)


def step_row(time_s: float, state: RigidBodyState, plant) -> list[float]:
    """The row of the step that began at ``time_s`` in ``state``; call after ``plant.advance()``."""
    fc = plant.fc
    return [time_s, *floats(state.position_m), *floats(state.velocity_m_s), *floats(state.quat),
            *floats(state.omega_rad_s), float(plant.commanded_thrust_n), *floats(plant.commanded_torque_nm),
            float(plant.last_thrust_n), *floats(plant.last_torque_nm), float(plant.last_saturated),
            float(fc.armed), float(fc.mode == Mode.OFFBOARD), *_setpoint(fc.setpoint)]


def encode_rows(rows: list[list[float]]) -> bytes:
    return np.asarray(rows, dtype="<f8").tobytes()


def decode_rows(payload: bytes) -> np.ndarray:
    """(n, WIDTH) rows of a batch; ValueError if the payload is not whole rows."""
    if len(payload) % (8 * WIDTH):
        raise ValueError(f"step batch of {len(payload)} bytes is not a whole number of {WIDTH}-column rows")
    return np.frombuffer(payload, dtype="<f8").reshape(-1, WIDTH)


def columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Named columns of (n, WIDTH) rows: (n,) for width 1, (n, width) otherwise."""
    out, i = {}, 0
    for name, width in FIELDS:
        out[name] = rows[:, i] if width == 1 else rows[:, i:i + width]
        i += width
    return out
