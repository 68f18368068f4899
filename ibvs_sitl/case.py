"""Simulation cases (``configs/cases/*.toml``): vehicle, camera, landmarks, controller, start and goal.

A case file has the tables ``[case]``, ``[start]``, ``[goal]``, ``[vehicle]``,
``[rotors]``, ``[camera]``, ``[sensing]``, ``[landmarks]``, ``[controller]``,
``[level]`` (the level mode, off by default), ``[timing]``, and optionally ``[wind]``,
``[clutter]`` (bright ground markings that are not landmarks, for the camera), and the plant's
``[render]`` / ``[frames]`` keys of a realistic camera (:class:`Picture`); every key is checked
(unknown keys are errors) and every unit is in its name. Poses are world frame (x, y level, z up, m) with yaw in rad.

A case may start from another one: ``[case] base = "case1.toml"`` (a path
relative to the file) loads that case first and overrides it key by key.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Iterable, Literal
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.controller import VirtualSpringGains
from companion.level import LevelSettings
from companion.moments import DegeneratePointSet, Moments, features_from_moments
from ibvs_common.overrides import apply_settings, format_setting
from ibvs_common.tomlconfig import ConfigError, build, load_toml_with_base
from sitl_plant.camera import PinholeCamera
from sitl_plant.config import FrameOutput
from sitl_plant.render import RenderSettings
from sitl_plant.rigid_body import RigidBodyParams
from sitl_plant.wind import WindSettings
from sitl_plant.world import Clutter, Landmarks, Pose, Rotors, Sensing, World

__all__ = ["CaseInfo", "Picture", "Timing", "Case", "load_case", "case_from_dict", "DesiredFeatures", "with_control_rate", "with_output",
           "RATES_CONTROL_RATE_HZ"]

RATES_CONTROL_RATE_HZ = 250.0
"""Body-rate setpoints' default rate (Hz): see :class:`Timing`."""

_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
MAX_DURATION_S = 3600.0
_SECTIONS = ("case", "start", "goal", "vehicle", "rotors", "camera", "sensing", "landmarks", "wind", "clutter", "controller",
             "level", "timing", "render", "frames")


@dataclass(frozen=True)
class CaseInfo:
    """Name (a plain file name: it names the run's folder), description, simulated duration (s,
    at most an hour), noise seed (>= 0), optional base case file."""

    name: str = "unnamed"
    description: str = ""
    duration_s: float = 30.0
    seed: int = 0
    base: str = ""

    def __post_init__(self) -> None:
        if not _PLAIN_NAME.fullmatch(self.name):
            raise ValueError(f"name {self.name!r} must be 1-64 letters, digits, '.', '_' or '-', starting with a letter "
                             "or digit (it names the run folder: no path)")
        if not (math.isfinite(self.duration_s) and 0 < self.duration_s <= MAX_DURATION_S):
            raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S:g}] s")
        if not 0 <= self.seed < 2**63:
            raise ValueError("seed must be a whole number >= 0")










@dataclass(frozen=True)
class Picture:
    """The plant's ``[render]`` and ``[frames]`` keys a case sets: its camera's realism (lens blur,
    lighting, exposure, noise: :class:`~sitl_plant.render.RenderSettings`) and the frames' wire
    (``raw`` or ``jpeg`` and its quality); the SITL plant config's own values for the rest."""

    render: tuple[tuple[str, Any], ...] = ()
    frames: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def from_case(cls, data: dict) -> Picture:
        render, frames = data.get("render") or {}, data.get("frames") or {}
        built_render, built_frames = build(RenderSettings, render, "render"), build(FrameOutput, frames, "frames")
        if built_frames.encoding not in ("raw", "jpeg"):
            raise ConfigError("[frames] encoding of a case must be raw or jpeg (ROS 2 output is the plant config's)")
        return cls(tuple((k, getattr(built_render, k)) for k in sorted(render)),
                   tuple((k, getattr(built_frames, k)) for k in sorted(frames)))


@dataclass(frozen=True)
class Timing:
    """When the companion acts: the physics period (s, whole ms: the plant's step and its flight
    controller's rate loop), the setpoints the companion sends (``output_mode``: body ``rates`` +
    thrust, or ``torque`` + thrust), their rate as the case writes it (``control_rate_hz``, Hz, a
    whole divisor of the physics rate; None: the output mode's own), and the telemetry decimation
    (steps).

    :attr:`setpoint_rate_hz` is the one rate every run uses, settled here: the case's, else body
    rates at 250 Hz, the fastest a real flight controller takes offboard over MAVLink (ArduCopter
    streams at most 250 Hz at its default loop rate; PX4 SITL streamed ~247 Hz when asked for 250),
    its rate loop and the physics still at 1 kHz; torque at every physics step, the paper's 1 kHz
    (a torque held for 4 ms makes the damping ``gamma dt / I`` = 5 and the attitude loop unstable).
    The plant streams HIGHRES_IMU at it and the companion answers each sample."""

    control_period_s: float = 0.001
    control_rate_hz: float | None = None
    output_mode: Literal["rates", "torque"] = "rates"
    record_every: int = 10

    def __post_init__(self) -> None:
        if not self.control_period_s > 0 or self.record_every < 1:
            raise ValueError("control_period_s > 0, record_every >= 1")
        if self.output_mode not in ("rates", "torque"):
            raise ValueError("output_mode must be rates or torque")
        rate = self.control_rate_hz
        if rate is not None and not (rate > 0 and abs(self.control_steps * self.control_period_s * rate - 1.0) < 1e-6):
            raise ValueError(f"control_rate_hz must be the physics rate {1 / self.control_period_s:g} Hz over a whole number")

    @property
    def setpoint_rate_hz(self) -> float:
        """Setpoints per second (Hz) of every run of this case (see the class docstring)."""
        if self.control_rate_hz is not None:
            return self.control_rate_hz
        return RATES_CONTROL_RATE_HZ if self.output_mode == "rates" else 1.0 / self.control_period_s

    @property
    def control_steps(self) -> int:
        """Physics steps per setpoint."""
        return max(1, round(1.0 / (self.setpoint_rate_hz * self.control_period_s)))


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
    wind: WindSettings = field(default_factory=WindSettings)
    clutter: Clutter = field(default_factory=Clutter)
    picture: Picture = field(default_factory=Picture)
    source: str = field(default="", compare=False)

    @property
    def world(self) -> World:
        """The plant's side of the case: vehicle, rotors, camera, sensing, landmarks, start pose, wind,
        ground clutter."""
        return World(vehicle=self.vehicle, rotors=self.rotors, camera=self.camera, sensing=self.sensing,
                     landmarks=self.landmarks, start=self.start, wind=self.wind, clutter=self.clutter)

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
    world = World.from_case(data)
    case = Case(
        info=build(CaseInfo, data.get("case"), "case"),
        start=world.start,
        goal=build(Pose, data.get("goal"), "goal"),
        vehicle=world.vehicle,
        rotors=world.rotors,
        camera=world.camera,
        sensing=world.sensing,
        landmarks=world.landmarks,
        controller=build(VirtualSpringGains, data.get("controller"), "controller"),
        timing=build(Timing, data.get("timing"), "timing"),
        level=build(LevelSettings, data.get("level"), "level"),
        wind=world.wind,
        clutter=world.clutter,
        picture=Picture.from_case(data),
        source=source,
    )
    _check_view(case, source)
    return case


def _check_view(case: Case, source: str) -> None:
    """The goal must look down on the landmarks and see a usable point set (``s*`` defined)."""
    height = case.goal.position_m[2] + case.camera.offset_flu_m[2] - float(case.landmarks.array[:, 2].mean())
    if height < 0.05:
        raise ConfigError(f"{source}: [goal] position_m must be at least 0.05 m above the landmarks' plane "
                          f"(the camera is {height:.3g} m above it)")
    try:
        desired = case.desired_features()
    except DegeneratePointSet as exc:
        raise ConfigError(f"{source}: [landmarks] seen from [goal] give no features: {exc}") from exc
    if not np.all(np.isfinite(desired.s_star)):
        raise ConfigError(f"{source}: [landmarks] seen from [goal] give non-finite features")



def load_case(path: str | Path, settings: Iterable[tuple[str, Any]] = ()) -> Case:
    """Load and validate a case file (following ``[case] base``), with each (``section.name``,
    value) of ``settings`` set over it (:mod:`ibvs_common.overrides`: ``ibvs-sitl run --set``)."""
    settings = tuple(settings)
    data = apply_settings(load_toml_with_base(path, "case"), settings)
    return case_from_dict(data, str(path) + "".join(f" --set {format_setting(k, v)}" for k, v in settings))


def with_output(case: Case, output_mode: str) -> Case:
    """``case`` sending ``output_mode`` setpoints (``rates`` or ``torque``) at that mode's rate,
    unless the case names one."""
    try:
        return dataclasses.replace(case, timing=dataclasses.replace(case.timing, output_mode=output_mode))
    except ValueError as exc:
        raise ConfigError(f"output mode {output_mode!r}: {exc}") from exc


def with_control_rate(case: Case, control_rate_hz: float) -> Case:
    """``case`` with the companion's setpoints at ``control_rate_hz`` (Hz; raises ConfigError if it does
    not divide the physics rate)."""
    try:
        timing = dataclasses.replace(case.timing, control_rate_hz=float(control_rate_hz))
    except ValueError as exc:
        raise ConfigError(f"control rate {control_rate_hz:g} Hz: {exc}") from exc
    return dataclasses.replace(case, timing=timing)
