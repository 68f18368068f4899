"""The one place where FLU/ENU (this project) meets FRD/NED (MAVLink).

* body FLU (x forward, y left, z up) <-> body FRD (x forward, y right, z down):
  ``v_frd = diag(1, -1, -1) v_flu``;
* world ENU (x east, y north, z up) <-> NED: ``v_ned = (y, x, -z)`` (the same
  map both ways). A yaw ``psi`` about z-up (0 = facing east) is the NED
  heading ``pi/2 - psi``.

Quaternions are scalar first. ``q_enu_flu`` rotates FLU vectors into the world;
``q_ned_frd`` (what MAVLink's ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET carry)
rotates FRD vectors into NED: ``q_ned_frd = q_ned_enu * q_enu_flu * q_flu_frd``.
"""

from __future__ import annotations

import math

import numpy as np

from companion.rotations import quat_multiply

__all__ = [
    "flu_to_frd",
    "frd_to_flu",
    "enu_to_ned",
    "ned_to_enu",
    "quat_enu_flu_to_ned_frd",
    "quat_ned_frd_to_enu_flu",
    "euler_ned_frd",
]

_S = 1.0 / math.sqrt(2.0)
_Q_NED_ENU = np.array([0.0, _S, _S, 0.0])  # 180 deg about (1, 1, 0)/sqrt(2)
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])  # 180 deg about x


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vector FLU -> FRD (the same map both ways)."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


frd_to_flu = flu_to_frd


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vector ENU (x east, y north, z up) -> NED."""
    return np.array([v[1], v[0], -v[2]], dtype=float)


ned_to_enu = enu_to_ned


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude FLU->ENU as the MAVLink attitude FRD->NED (w, x, y, z), w >= 0."""
    q = quat_multiply(_Q_NED_ENU, quat_multiply(np.asarray(q_enu_flu, dtype=float), _Q_FLU_FRD))
    return -q if q[0] < 0 else q


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """MAVLink attitude FRD->NED as FLU->ENU (w, x, y, z), w >= 0."""
    q = quat_multiply(_Q_NED_ENU, quat_multiply(np.asarray(q_ned_frd, dtype=float), _Q_FLU_FRD))
    return -q if q[0] < 0 else q


def euler_ned_frd(q_ned_frd: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a FRD->NED quaternion, z-y-x (the ATTITUDE message's angles)."""
    w, x, y, z = q_ned_frd
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
