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

from ibvs_common import tag_family
from ibvs_common.frames import quat_from_euler
from ibvs_common.tomlconfig import build
from sitl_plant.camera import PinholeCamera
from sitl_plant.rigid_body import RigidBodyParams
from sitl_plant.wind import WindSettings

__all__ = ["Pose", "Rotors", "Sensing", "Landmarks", "Clutter", "Scenario", "World", "WORLD_TABLES"]


MAX_RANGE_M = 10_000.0
"""A start, goal or landmark farther than this (m) from the origin is no case of this project."""
MAX_HEIGHT_M = 1_000.0
MAX_LANDMARKS = 64
"""More landmarks than this are refused: the renderer and the detector scale with them."""


@dataclass(frozen=True)
class Pose:
    """Position (m, world z-up) and yaw (rad, about world z) of a level vehicle."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        x, y, z = self.position_m
        if not all(map(math.isfinite, (x, y, z, self.yaw_rad))):
            raise ValueError("position_m and yaw_rad must be finite")
        if not (abs(x) <= MAX_RANGE_M and abs(y) <= MAX_RANGE_M and 0.0 <= z <= MAX_HEIGHT_M):
            raise ValueError(f"position_m must be within +-{MAX_RANGE_M:g} m and 0-{MAX_HEIGHT_M:g} m up (not below the ground)")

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

    def __post_init__(self) -> None:
        if not (math.isfinite(self.arm_m) and 0.01 <= self.arm_m <= 5.0):
            raise ValueError("arm_m must be in 0.01-5 m")
        if not (math.isfinite(self.torque_ratio_m) and 0.0 <= self.torque_ratio_m <= 1.0):
            raise ValueError("torque_ratio_m must be in 0-1 m")
        if not (self.max_thrust_n > 0 and self.min_thrust_n < self.max_thrust_n) or self.min_thrust_n == math.inf:
            raise ValueError("need max_thrust_n > 0 (inf: no saturation) and min_thrust_n < max_thrust_n (-inf: none)")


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
        if not (0 < self.image_period_s <= 10.0 and 0 <= self.noise_px <= 100.0):
            raise ValueError("image_period_s must be in (0, 10] s and noise_px in 0-100 px (finite)")
        if len(self.attitude_bias_deg) != 3 or not all(math.isfinite(v) and abs(v) <= 10 for v in self.attitude_bias_deg):
            raise ValueError("attitude_bias_deg must be 3 finite angles within +-10 deg")
        if not (0 <= self.attitude_noise_deg <= 5 and self.attitude_noise_time_s > 0):
            raise ValueError("attitude_noise_deg must be in 0-5 deg and attitude_noise_time_s > 0")


@dataclass(frozen=True)
class Landmarks:
    """Landmark positions on the ground (m, world), at least 3, not isotropic, and what marks them:
    ``marker = "disc"`` (white discs of the ``[render]`` radius) or a fiducial family
    (:data:`~ibvs_common.tag_family.FAMILIES`, e.g. ``apriltag_36h11``): flat square markers of
    ``tag_size_m`` (the black square's side, m) centred on the points, their top edge towards world
    +y, with ids ``tag_ids`` (default 0, 1, ... in the points' order) and a white quiet zone of one cell."""

    points_m: tuple[tuple[float, float, float], ...] = ()
    marker: str = "disc"
    tag_size_m: float = 0.2
    tag_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not 3 <= len(self.points_m) <= MAX_LANDMARKS:
            raise ValueError(f"need at least 3 landmarks and at most {MAX_LANDMARKS}")
        if not all(math.isfinite(v) and abs(v) <= MAX_RANGE_M for p in self.points_m for v in p):
            raise ValueError(f"landmark coordinates must be finite, within +-{MAX_RANGE_M:g} m")
        if self.tags:
            tag_family.check_ids(self.marker, self.ids)
            if len(self.ids) != len(self.points_m):
                raise ValueError(f"tag_ids names {len(self.ids)} markers for {len(self.points_m)} points")
            if not (math.isfinite(self.tag_size_m) and 0.01 <= self.tag_size_m <= 10.0):
                raise ValueError("tag_size_m must be in 0.01-10 m")

    @property
    def tags(self) -> bool:
        """Whether the landmarks are fiducial markers (not discs)."""
        if self.marker == "disc":
            return False
        tag_family.dictionary(self.marker)  # ValueError naming the families
        return True

    @property
    def ids(self) -> tuple[int, ...]:
        """The markers' ids in the points' order."""
        return tuple(self.tag_ids) or tuple(range(len(self.points_m)))

    @property
    def array(self) -> np.ndarray:
        """(N, 3) positions, m, world z-up."""
        return np.array(self.points_m, dtype=float)


@dataclass(frozen=True)
class Clutter:
    """What lies on the ground besides the landmarks (world m, on z = 0): bright markings drawn at
    the landmarks' grey, discs ``(x, y, radius)`` and painted lines ``(x0, y0, x1, y1, width)``;
    and dark ``occluders_m`` discs ``(x, y, radius)`` drawn over the landmarks, at the ground's
    darkest grey (a leaf, a foot, a shadow's edge on a marker). None by default."""

    discs_m: tuple[tuple[float, float, float], ...] = ()
    lines_m: tuple[tuple[float, float, float, float, float], ...] = ()
    occluders_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if len(self.discs_m) + len(self.lines_m) + len(self.occluders_m) > MAX_LANDMARKS:
            raise ValueError(f"at most {MAX_LANDMARKS} clutter items")
        if (any(len(d) != 3 for d in (*self.discs_m, *self.occluders_m)) or any(len(ln) != 5 for ln in self.lines_m)):
            raise ValueError("discs_m and occluders_m items are [x, y, radius], lines_m items [x0, y0, x1, y1, width] (m)")
        values = [v for item in (*self.discs_m, *self.lines_m, *self.occluders_m) for v in item]
        if not all(math.isfinite(v) and abs(v) <= MAX_RANGE_M for v in values):
            raise ValueError(f"clutter coordinates must be finite, within +-{MAX_RANGE_M:g} m")
        if (not all(0 < d[2] <= 10.0 for d in (*self.discs_m, *self.occluders_m))
                or not all(0 < ln[4] <= 10.0 for ln in self.lines_m)):
            raise ValueError("clutter radius and width in (0, 10] m")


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
    clutter: Clutter = field(default_factory=Clutter)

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
                "landmarks": Landmarks, "start": Pose, "wind": WindSettings, "clutter": Clutter}
