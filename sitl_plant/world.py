"""The simulated world of a run: vehicle, rotors, camera, landmarks, image sensing, start pose.

These tables are shared by the plant configuration (``configs/plant.toml``)
and the case files (``configs/cases/*.toml``), which add a goal and a
controller that the plant never reads. Poses are world frame (x, y level,
z up, m) with yaw in rad about z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ibvs_common.frames import quat_from_euler
from ibvs_common.tomlconfig import build
from sitl_plant.camera import PinholeCamera
from sitl_plant.rigid_body import RigidBodyParams
from sitl_plant.wind import WindSettings

__all__ = ["Pose", "Rotors", "Sensing", "Landmarks", "Scenario", "World", "WORLD_TABLES"]


@dataclass(frozen=True)
class Pose:
    """Position (m, world z-up) and yaw (rad, about world z) of a level vehicle."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    yaw_rad: float = 0.0

    @property
    def quat(self) -> np.ndarray:
        """Attitude (w, x, y, z), body FLU -> world z-up."""
        return quat_from_euler(0.0, 0.0, self.yaw_rad)


@dataclass(frozen=True)
class Rotors:
    """Eq. 65 geometry (m) and per-rotor thrust range (N); ``inf`` bounds = no saturation."""

    arm_m: float = 0.30
    torque_ratio_m: float = 0.0158
    min_thrust_n: float = -math.inf
    max_thrust_n: float = math.inf


@dataclass(frozen=True)
class Sensing:
    """Image period (s) and pixel noise s.d. (px) of the landmark measurements; the error of the
    attitude the flight controller reports (body FLU; the reported attitude is the true one turned
    by it), as a real estimator's: a constant bias (roll, pitch, yaw in deg) and a noise of
    ``attitude_noise_deg`` s.d. per axis, correlated over ``attitude_noise_time_s``
    (:mod:`sitl_plant.attitude_error`)."""

    image_period_s: float = 0.033
    noise_px: float = 0.0
    attitude_bias_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_noise_deg: float = 0.0
    attitude_noise_time_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.image_period_s > 0 or self.noise_px < 0:
            raise ValueError("image_period_s must be > 0 and noise_px >= 0")
        if len(self.attitude_bias_deg) != 3 or not all(math.isfinite(v) and abs(v) <= 10 for v in self.attitude_bias_deg):
            raise ValueError("attitude_bias_deg must be 3 finite angles within +-10 deg")
        if not (0 <= self.attitude_noise_deg <= 5 and self.attitude_noise_time_s > 0):
            raise ValueError("attitude_noise_deg must be in 0-5 deg and attitude_noise_time_s > 0")


@dataclass(frozen=True)
class Landmarks:
    """Landmark positions on the ground (m, world), at least 3, not isotropic."""

    points_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if len(self.points_m) < 3:
            raise ValueError("need at least 3 landmarks")

    @property
    def array(self) -> np.ndarray:
        """(N, 3) positions, m, world z-up."""
        return np.array(self.points_m, dtype=float)


@dataclass(frozen=True)
class Scenario:
    """Name of the run's world (a case name) and the seed of every noise source."""

    name: str = ""
    seed: int = 0


_DEFAULT_LANDMARKS = ((0.24, 0.03, 0.0), (0.05, 0.12, 0.0), (-0.22, 0.04, 0.0), (-0.06, -0.12, 0.0))


@dataclass(frozen=True)
class World:
    """The physical tables: ``[vehicle] [rotors] [camera] [sensing] [landmarks] [wind]`` and an optional ``[start]``."""

    vehicle: RigidBodyParams = field(default_factory=RigidBodyParams)
    rotors: Rotors = field(default_factory=lambda: Rotors(min_thrust_n=0.0, max_thrust_n=6.0))
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    sensing: Sensing = field(default_factory=Sensing)
    landmarks: Landmarks = field(default_factory=lambda: Landmarks(_DEFAULT_LANDMARKS))
    start: Pose | None = None
    wind: WindSettings = field(default_factory=WindSettings)

    @classmethod
    def from_case(cls, data: dict) -> World:
        """The world of a parsed case file; a missing table takes its dataclass defaults (rotors
        unlimited, start at Point A). Other tables of the file are not looked at."""
        return cls(**{name: build(kind, data.get(name), name) for name, kind in WORLD_TABLES.items()})

    @staticmethod
    def scenario_of_case(data: dict) -> Scenario:
        """Name and seed from a parsed case file's ``[case]`` table."""
        info = data.get("case", {})
        return build(Scenario, {k: info[k] for k in ("name", "seed") if k in info}, "case")


WORLD_TABLES = {"vehicle": RigidBodyParams, "rotors": Rotors, "camera": PinholeCamera, "sensing": Sensing,
                "landmarks": Landmarks, "start": Pose, "wind": WindSettings}
