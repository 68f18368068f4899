"""A recorded closed-loop run, in process or from a two-process SITL run: the arrays every report reads."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Trajectory"]


@dataclass(frozen=True)
class Trajectory:
    """Recorded run. Rows are samples at ``time_s``; frames are in the world z-up frame.

    position_m (N, 3), quat (N, 4) body FLU -> world, features (N, 4) (held
    values), thrust_n (N,), torque_nm (N, 3, FLU, as realised), saturated (N,)
    bool; image_time_s (M,) and image_points (M, n, 2) normalized points of the
    frames used; s_star (4,); goal position (3,) and yaw; frames_taken,
    frames_dropped; diverged (the run was stopped: non-finite state, below
    ground or beyond 1 km); events: the flight controller's messages in order (mode changes,
    touchdown and its speed), where the run kept them.
    """

    time_s: np.ndarray
    position_m: np.ndarray
    quat: np.ndarray
    features: np.ndarray
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    saturated: np.ndarray
    image_time_s: np.ndarray
    image_points: np.ndarray
    s_star: np.ndarray
    goal_position_m: np.ndarray
    goal_yaw_rad: float
    control_steps: int
    frames_taken: int
    frames_dropped: int
    diverged: bool
    events: tuple[str, ...] = ()

    @property
    def euler_rad(self) -> np.ndarray:
        """(N, 3) roll, pitch, yaw (rad) of the z-y-x convention (FLU body, z-up world)."""
        w, x, y, z = self.quat.T
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.column_stack([roll, pitch, yaw])

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.euler_rad[:, 2]

    @property
    def tilt_rad(self) -> np.ndarray:
        """(N,) angle between body z and world up (rad)."""
        x, y = self.quat[:, 1], self.quat[:, 2]
        return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))

    @property
    def position_error_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_m - self.goal_position_m, axis=1)

    @property
    def yaw_error_rad(self) -> np.ndarray:
        return (self.yaw_rad - self.goal_yaw_rad + math.pi) % (2 * math.pi) - math.pi

    @property
    def feature_error(self) -> np.ndarray:
        err = self.features - self.s_star
        err[:, 3] = (err[:, 3] + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        return err
