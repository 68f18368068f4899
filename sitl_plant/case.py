"""Simulation cases (``configs/cases/*.toml``): vehicle, camera, landmarks, controller, start and goal.

A case file has the tables ``[case]``, ``[start]``, ``[goal]``, ``[vehicle]``,
``[rotors]``, ``[camera]``, ``[sensing]``, ``[landmarks]``, ``[controller]``,
``[level]`` (the level mode, off by default) and ``[timing]``; every key is checked (unknown keys are errors) and every unit is
in its name. Poses are world frame (x, y level, z up, m) with yaw in rad.

A case may start from another one: ``[case] base = "case1.toml"`` (a path
relative to the file) loads that case first and overrides it key by key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.controller import VirtualSpringGains
from companion.level import LevelSettings
from companion.moments import Moments, features_from_moments
from companion.rotations import quat_from_euler
from companion.tomlconfig import ConfigError, build, load_toml
from sitl_plant.camera import PinholeCamera
from sitl_plant.rigid_body import RigidBodyParams

__all__ = ["CaseInfo", "Pose", "Rotors", "Sensing", "Landmarks", "Timing", "Case", "load_case", "DesiredFeatures"]

_SECTIONS = ("case", "start", "goal", "vehicle", "rotors", "camera", "sensing", "landmarks", "controller", "level", "timing")


@dataclass(frozen=True)
class CaseInfo:
    """Name, description, simulated duration (s), noise seed, optional base case file."""

    name: str = "unnamed"
    description: str = ""
    duration_s: float = 30.0
    seed: int = 0
    base: str = ""


@dataclass(frozen=True)
class Pose:
    """Position (m, world z-up) and yaw (rad, about world z) of a level vehicle."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    yaw_rad: float = 0.0

    @property
    def quat(self) -> np.ndarray:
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
    """Image period (s) and pixel noise s.d. (px) of the landmark measurements."""

    image_period_s: float = 0.033
    noise_px: float = 0.0

    def __post_init__(self) -> None:
        if not self.image_period_s > 0 or self.noise_px < 0:
            raise ValueError("image_period_s must be > 0 and noise_px >= 0")


@dataclass(frozen=True)
class Landmarks:
    """Landmark positions on the ground (m, world), at least 3, not isotropic."""

    points_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if len(self.points_m) < 3:
            raise ValueError("need at least 3 landmarks")

    @property
    def array(self) -> np.ndarray:
        return np.array(self.points_m, dtype=float)


@dataclass(frozen=True)
class Timing:
    """Control period (s), physics sub-steps per control period, telemetry decimation."""

    control_period_s: float = 0.001
    physics_substeps: int = 1
    record_every: int = 10

    def __post_init__(self) -> None:
        if not self.control_period_s > 0 or self.physics_substeps < 1 or self.record_every < 1:
            raise ValueError("control_period_s > 0, physics_substeps >= 1, record_every >= 1")


@dataclass(frozen=True)
class DesiredFeatures:
    """``s*`` (4,) and the scale ``(Z*, a*)`` that makes ``a_n`` the depth (m)."""

    s_star: np.ndarray
    z_star_m: float
    a_star: float


@dataclass(frozen=True)
class Case:
    info: CaseInfo
    start: Pose
    goal: Pose
    vehicle: RigidBodyParams
    rotors: Rotors
    camera: PinholeCamera
    sensing: Sensing
    landmarks: Landmarks
    controller: VirtualSpringGains
    timing: Timing
    level: LevelSettings = field(default_factory=LevelSettings)
    source: str = field(default="", compare=False)

    @property
    def controller_mode(self) -> str:
        """``paper`` (eq. 56 as published, corrected) or ``level`` (companion.level)."""
        return "level" if self.level.enabled else "paper"

    def desired_features(self) -> DesiredFeatures:
        """``s*`` seen from the goal pose, with ``Z*`` its camera depth above the ground plane."""
        pts = self.camera.normalized(self.landmarks.array, np.array(self.goal.position_m), self.goal.quat)
        moments = Moments.from_points(pts)
        z_star = self.goal.position_m[2] + self.camera.offset_flu_m[2] - float(self.landmarks.array[:, 2].mean())
        return DesiredFeatures(features_from_moments(moments, z_star, moments.a), z_star, moments.a)


def case_from_dict(data: dict, source: str = "") -> Case:
    """Build a :class:`Case` from parsed TOML; raises :class:`ConfigError` on any bad key/value."""
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{source}: unknown section(s) {unknown}; allowed: {list(_SECTIONS)}")
    if "controller" not in data or "mass_kg" not in data["controller"]:
        raise ConfigError(f"{source}: [controller] mass_kg is required")
    return Case(
        info=build(CaseInfo, data.get("case"), "case"),
        start=build(Pose, data.get("start"), "start"),
        goal=build(Pose, data.get("goal"), "goal"),
        vehicle=build(RigidBodyParams, data.get("vehicle"), "vehicle"),
        rotors=build(Rotors, data.get("rotors"), "rotors"),
        camera=build(PinholeCamera, data.get("camera"), "camera"),
        sensing=build(Sensing, data.get("sensing"), "sensing"),
        landmarks=build(Landmarks, data.get("landmarks"), "landmarks"),
        controller=build(VirtualSpringGains, data.get("controller"), "controller"),
        timing=build(Timing, data.get("timing"), "timing"),
        level=build(LevelSettings, data.get("level"), "level"),
        source=source,
    )


def _merge(base: dict, override: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for section, table in override.items():
        if isinstance(table, dict) and isinstance(out.get(section), dict):
            out[section].update(table)
        else:
            out[section] = table
    return out


def _load_with_bases(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: base cases form a cycle")
    data = load_toml(path)
    base = data.get("case", {}).get("base", "")
    if not base:
        return data
    merged = _merge(_load_with_bases(path.parent / base, seen + (path,)), data)
    merged["case"].pop("base", None)
    return merged


def load_case(path: str | Path) -> Case:
    """Load and validate a case file (following ``[case] base``)."""
    return case_from_dict(_load_with_bases(Path(path)), str(path))
