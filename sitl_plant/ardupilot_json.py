"""ArduPilot SITL's JSON physics interface, the plant's side of it (pure: no sockets).

ArduPilot (``arducopter --model JSON``) sends a binary servo packet per physics
step to UDP 9002 and waits for one line of JSON with the state after the step
(``libraries/SITL/SIM_JSON.cpp`` in ArduPilot is the reference):

* servo packet, little-endian: ``uint16 magic`` (18458 for 16 channels, 29569
  for 32), ``uint16 frame_rate`` (Hz), ``uint32 frame_count``, ``uint16 pwm[16|32]``
  (us); a repeated ``frame_count`` is a resend (answer again, do not step);
* the reply: ``{"timestamp":S,"imu":{"gyro":[..],"accel_body":[..]},"position":[..],
  "velocity":[..],"quaternion":[..]}`` and a newline: timestamp in s (ArduPilot's
  clock follows it), gyro rad/s and specific force m/s^2 in body FRD, position (m from
  home) and velocity (m/s) in NED, the attitude quaternion (w, x, y, z) NED <- FRD.
  ArduPilot's parser finds each key by ``strstr`` and reads the value 2 characters after
  the key's end: no space may follow a colon.

Rotors: ArduCopter's quad frames (``FRAME_CLASS 1``), its motor numbering, and
a thrust curve ArduCopter can invert exactly: rotor thrust ``f = f_max t^2`` with
``t = (pwm - 1000) / 1000`` clamped to [0, 1], i.e. ``MOT_THST_EXPO 1``,
``MOT_PWM_MIN 1000``, ``MOT_PWM_MAX 2000``, ``MOT_SPIN_MIN 0``, ``MOT_SPIN_MAX 1``.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd
from sitl_plant.rigid_body import RigidBodyState

__all__ = ["ServoPacket", "decode_servo_packet", "RotorGeometry", "PLUS", "X", "FRAMES", "rotor_thrusts", "wrench", "sensor_line"]

SERVO_MAGIC = {18458: 16, 29569: 32}


@dataclass(frozen=True)
class ServoPacket:
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def decode_servo_packet(data: bytes) -> ServoPacket:
    """The servo packet in ``data``; ValueError naming what is wrong with it."""
    if len(data) < 2:
        raise ValueError(f"servo packet of {len(data)} bytes")
    (magic,) = struct.unpack_from("<H", data)
    channels = SERVO_MAGIC.get(magic)
    if channels is None:
        raise ValueError(f"servo packet magic {magic}, expected 18458 or 29569")
    size = 8 + 2 * channels
    if len(data) != size:
        raise ValueError(f"servo packet of {len(data)} bytes, expected {size} for {channels} channels")
    _, rate, count, *pwm = struct.unpack(f"<HHI{channels}H", data)
    return ServoPacket(rate, count, tuple(pwm))


@dataclass(frozen=True)
class RotorGeometry:
    """ArduCopter motor i (1-based, in order) at ``positions[i-1]`` (x, y in units of the arm,
    body FLU), spinning so that its reaction torque is ``spin[i-1]`` (+1: +z FLU, a CW propeller)."""

    name: str
    positions: tuple[tuple[float, float], ...]
    spin: tuple[int, ...]


_S = 1.0 / math.sqrt(2.0)
PLUS = RotorGeometry("+", ((0.0, -1.0), (0.0, 1.0), (1.0, 0.0), (-1.0, 0.0)), (-1, -1, 1, 1))
"""FRAME_TYPE 0: motor 1 right, 2 left (CCW), 3 front, 4 back (CW): the paper's '+' (eq. 65)."""
X = RotorGeometry("x", ((_S, -_S), (-_S, _S), (_S, _S), (-_S, -_S)), (-1, -1, 1, 1))
"""FRAME_TYPE 1: motor 1 front-right, 2 back-left (CCW), 3 front-left, 4 back-right (CW)."""
FRAMES = {"+": PLUS, "x": X}


def rotor_thrusts(pwm_us, max_thrust_n: float) -> np.ndarray:
    """Thrust (N) of the four motors from their PWM (us): ``f_max ((pwm - 1000) / 1000)^2``."""
    t = np.clip((np.asarray(pwm_us[:4], dtype=float) - 1000.0) / 1000.0, 0.0, 1.0)
    return max_thrust_n * t * t


def wrench(geometry: RotorGeometry, thrusts_n: np.ndarray, arm_m: float, torque_ratio_m: float) -> tuple[float, np.ndarray]:
    """Collective thrust (N, +z body) and torque (N m, FLU) of the rotors' thrusts."""
    xy = np.asarray(geometry.positions) * arm_m
    f = np.asarray(thrusts_n, dtype=float)
    torque = np.array([float(xy[:, 1] @ f), float(-(xy[:, 0] @ f)), float(torque_ratio_m * (np.asarray(geometry.spin) @ f))])
    return float(f.sum()), torque


def sensor_line(time_s: float, state: RigidBodyState, gyro_flu: np.ndarray, specific_force_flu: np.ndarray) -> bytes:
    """The JSON reply of a step: the state at ``time_s`` with the IMU sample (FLU) converted."""
    q = quat_enu_flu_to_ned_frd(state.quat)
    body = {
        "timestamp": round(time_s, 9),
        "imu": {"gyro": flu_to_frd(gyro_flu).tolist(), "accel_body": flu_to_frd(specific_force_flu).tolist()},
        "position": enu_to_ned(state.position_m).tolist(),
        "velocity": enu_to_ned(state.velocity_m_s).tolist(),
        "quaternion": q.tolist(),
    }
    return (json.dumps(body, separators=(",", ":")) + "\n").encode()
