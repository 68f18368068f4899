"""Rotations and frame conversions: the one place where FLU/ENU (this project) meets FRD/NED (MAVLink).

Conventions used everywhere in this project:

* Quaternions are Hamilton, scalar first ``q = (w, x, y, z)``.
* A vehicle attitude quaternion ``q_enu_flu`` rotates body FLU vectors into
  the world frame (x, y level, z up): ``v_world = R(q) @ v_body``.
* Angular rates ``omega`` are body FLU in rad/s.
* body FLU (x forward, y left, z up) <-> body FRD (x forward, y right, z
  down): ``v_frd = diag(1, -1, -1) v_flu``; the camera axes (x forward, y
  right, z down = optical axis) are the body FRD axes: :data:`CAMERA_FROM_BODY`.
* world ENU (x east, y north, z up) <-> NED: ``v_ned = (y, x, -z)`` (the same
  map both ways). A yaw ``psi`` about z-up (0 = facing east) is the NED
  heading ``pi/2 - psi``.
* ``q_ned_frd`` (what MAVLink's ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET
  carry) rotates FRD vectors into NED: ``q_ned_frd = q_ned_enu * q_enu_flu * q_flu_frd``.

These are pure numpy functions; none allocates more than a 3x3 matrix, and
none calls ``np.cross`` (it costs ~15 us per call, too slow for a 1 kHz loop).
"""


from __future__ import annotations

import math

import numpy as np

__all__ = [
    "skew",
    "quat_to_matrix",
    "quat_multiply",
    "quat_normalize",
    "quat_from_axis_angle",
    "quat_from_euler",
    "quat_integrate",
    "turned",
    "yaw_of",
    "tilt_of",
    "gravity_direction",
    "CAMERA_FROM_BODY",
    "flu_to_frd",
    "floats",
    "frd_to_flu",
    "enu_to_ned",
    "ned_to_enu",
    "quat_enu_flu_to_ned_frd",
    "quat_ned_frd_to_enu_flu",
    "euler_ned_frd",
]

CAMERA_FROM_BODY = np.diag([1.0, -1.0, -1.0])
"""``cR_r``: body FLU vectors -> camera axes (x forward, y right, z down = the body FRD axes)."""


def skew(a: np.ndarray) -> np.ndarray:
    """Return the 3x3 matrix ``[a]x`` with ``[a]x @ b == a x b``."""
    return np.array(
        [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=float
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit quaternion ``q = (w, x, y, z)`` (body -> world)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` (apply ``q`` first, then ``p``)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` with the scalar part made non-negative."""
    q = np.asarray(q, dtype=float)
    q = q / math.sqrt(float(q @ q))
    return -q if q[0] < 0 else q


def quat_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Quaternion of a rotation by ``angle_rad`` about the unit vector ``axis``."""
    axis = np.asarray(axis, dtype=float)
    half = 0.5 * angle_rad
    return np.concatenate(([math.cos(half)], math.sin(half) * axis))


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Quaternion of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (FLU body, z-up world)."""
    qz = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw_rad)
    qy = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch_rad)
    qx = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), roll_rad)
    return quat_multiply(qz, quat_multiply(qy, qx))


def floats(v) -> list[float] | tuple[float, ...]:
    """The entries of a small vector (numpy array or sequence) as plain floats: the hot 1 kHz paths
    do their 3- and 4-vector arithmetic on these, which costs less than numpy at that size. A tuple
    is taken to hold plain numbers already and is returned as it is."""
    if type(v) is tuple:
        return v
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


def quat_integrate(q: np.ndarray, omega_flu: np.ndarray, dt_s: float) -> np.ndarray:
    """Attitude after turning at the constant body rate ``omega_flu`` (rad/s) for ``dt_s``.

    Uses the exact exponential map, so a constant rate about one axis is
    integrated without error; the result is renormalised.
    """
    wx, wy, wz = floats(omega_flu)
    return np.array(turned(*floats(q), wx, wy, wz, dt_s))


def turned(pw: float, px: float, py: float, pz: float, wx: float, wy: float, wz: float,
           dt_s: float) -> tuple[float, float, float, float]:
    """:func:`quat_integrate` on plain floats: ``(w, x, y, z)`` turned at the body rate
    ``(wx, wy, wz)`` (rad/s, FLU) for ``dt_s``, renormalised, ``w >= 0``."""
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = rate * dt_s
    if angle < 1e-12:
        dw, dx, dy, dz = 1.0, 0.5 * dt_s * wx, 0.5 * dt_s * wy, 0.5 * dt_s * wz
    else:
        sin_half = math.sin(0.5 * angle) / rate
        dw, dx, dy, dz = math.cos(0.5 * angle), sin_half * wx, sin_half * wy, sin_half * wz
    w = pw * dw - px * dx - py * dy - pz * dz
    x = pw * dx + px * dw + py * dz - pz * dy
    y = pw * dy - px * dz + py * dw + pz * dx
    z = pw * dz + px * dy - py * dx + pz * dw
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return w / n, x / n, y / n, z / n


def yaw_of(q: np.ndarray) -> float:
    """Heading (rad, counter-clockwise about world z-up from world x) of the body x axis."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def tilt_of(q: np.ndarray) -> float:
    """Angle (rad) between the body z axis and world up."""
    w, x, y, z = q
    cos_tilt = 1 - 2 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


def gravity_direction(q: np.ndarray) -> np.ndarray:
    """Unit gravity direction in body FLU, ``y = R(q)^T (0, 0, -1)``; level gives (0, 0, -1)."""
    w, x, y, z = floats(q)
    return np.array([2 * (w * y - x * z), -2 * (y * z + w * x), 2 * (x * x + y * y) - 1])

_S = 1.0 / math.sqrt(2.0)


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vector FLU -> FRD (the same map both ways)."""
    x, y, z = floats(v)
    return np.array([x, -y, -z])


frd_to_flu = flu_to_frd


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vector ENU (x east, y north, z up) -> NED."""
    x, y, z = floats(v)
    return np.array([y, x, -z])


ned_to_enu = enu_to_ned


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude FLU->ENU as the MAVLink attitude FRD->NED (w, x, y, z), w >= 0:
    ``q_NED_ENU * q * q_FLU_FRD`` (180 deg about (1, 1, 0)/sqrt(2), and about x), multiplied out
    on plain floats (two numpy quaternion products cost ~6 us; the plant and the companion
    convert an attitude every step)."""
    w, x, y, z = floats(q_enu_flu)
    # q * (0, 1, 0, 0) = (-x, w, z, -y); then (0, s, s, 0) * that
    qw, qx, qy, qz = -_S * (w + z), -_S * (x + y), _S * (y - x), _S * (z - w)
    return np.array([-qw, -qx, -qy, -qz] if qw < 0 else [qw, qx, qy, qz])


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """MAVLink attitude FRD->NED as FLU->ENU (w, x, y, z), w >= 0. Both 180 deg turns are their own
    inverses (up to the quaternion's sign), so this is the same map as :func:`quat_enu_flu_to_ned_frd`."""
    return quat_enu_flu_to_ned_frd(q_ned_frd)


def euler_ned_frd(q_ned_frd: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a FRD->NED quaternion, z-y-x (the ATTITUDE message's angles)."""
    w, x, y, z = q_ned_frd
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
