"""``sitl-plant`` configuration (``configs/plant.toml``), strictly loaded.

Tables: the physical world as in a case file (``[vehicle]``, ``[rotors]``,
``[camera]``, ``[sensing]``, ``[landmarks]``), plus ``[imu]``,
``[telemetry]``, ``[flight_controller]``, ``[clock]``, ``[render]``,
``[ground]``, ``[zenoh]`` and ``[mavlink]``. A case file given with ``--case``
replaces the physical tables and sets the start pose; without one the vehicle
stands disarmed on the ground below Point A.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from companion.tomlconfig import ConfigError, build, load_toml
from sitl_plant.camera import PinholeCamera
from sitl_plant.case import Landmarks, Pose, Rotors, Sensing, load_case
from sitl_plant.flight_controller import FcParams
from sitl_plant.imu import ImuNoise
from sitl_plant.render import RenderSettings
from sitl_plant.rigid_body import RigidBodyParams

__all__ = ["Telemetry", "Clock", "FrameOutput", "Ground", "ZenohSettings", "MavlinkSettings", "PlantConfig", "load_plant_config"]


@dataclass(frozen=True)
class Telemetry:
    """Stream rates (Hz, sim time). ATTITUDE, ATTITUDE_QUATERNION and HIGHRES_IMU go at ``imu_rate_hz``."""

    imu_rate_hz: float = 1000.0
    position_rate_hz: float = 50.0
    status_rate_hz: float = 2.0
    heartbeat_rate_hz: float = 1.0

    def __post_init__(self) -> None:
        if min(self.imu_rate_hz, self.position_rate_hz, self.status_rate_hz, self.heartbeat_rate_hz) <= 0:
            raise ValueError("rates must be > 0")


@dataclass(frozen=True)
class Clock:
    """``lockstep`` or ``realtime``; physics/control step (s, whole ms); lockstep wait (s, wall)."""

    mode: Literal["lockstep", "realtime"] = "realtime"
    step_s: float = 0.001
    lockstep_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError("mode must be 'lockstep' or 'realtime'")
        ms = self.step_s * 1000.0
        if not self.step_s > 0 or abs(ms - round(ms)) > 1e-9:
            raise ValueError("step_s must be a whole number of milliseconds (setpoints are stamped in ms)")
        if not self.lockstep_timeout_s > 0:
            raise ValueError("lockstep_timeout_s must be > 0")


@dataclass(frozen=True)
class FrameOutput:
    """How frames go out: ``raw``, ``jpeg`` or ``ros2`` payloads (see companion.image_wire)."""

    encoding: Literal["raw", "jpeg", "ros2"] = "raw"
    jpeg_quality: int = 95

    def __post_init__(self) -> None:
        if self.encoding not in ("raw", "jpeg", "ros2"):
            raise ValueError("encoding must be raw, jpeg or ros2")


@dataclass(frozen=True)
class Ground:
    """Height of the centre of mass above the ground when standing on the gear (m)."""

    gear_height_m: float = 0.1


@dataclass(frozen=True)
class ZenohSettings:
    """Zenoh session: key namespace, mode (peer/client/router), endpoints. Scouting is always off."""

    namespace: str = "ibvs"
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()


@dataclass(frozen=True)
class MavlinkSettings:
    """pymavlink connection strings (one link each) and an optional signing key file."""

    urls: tuple[str, ...] = ("udpin:127.0.0.1:14540",)
    signing_key_file: str = ""


@dataclass(frozen=True)
class PlantConfig:
    vehicle: RigidBodyParams = field(default_factory=RigidBodyParams)
    rotors: Rotors = field(default_factory=lambda: Rotors(min_thrust_n=0.0, max_thrust_n=6.0))
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    sensing: Sensing = field(default_factory=Sensing)
    landmarks: Landmarks = field(default_factory=lambda: Landmarks(((0.24, 0.03, 0.0), (0.05, 0.12, 0.0), (-0.22, 0.04, 0.0), (-0.06, -0.12, 0.0))))
    imu: ImuNoise = field(default_factory=ImuNoise)
    telemetry: Telemetry = field(default_factory=Telemetry)
    flight_controller: FcParams = field(default_factory=FcParams)
    clock: Clock = field(default_factory=Clock)
    render: RenderSettings = field(default_factory=RenderSettings)
    frames: FrameOutput = field(default_factory=FrameOutput)
    ground: Ground = field(default_factory=Ground)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    mavlink: MavlinkSettings = field(default_factory=MavlinkSettings)
    start: Pose | None = None
    seed: int = 0
    case_name: str = ""


_TABLES = {
    "vehicle": RigidBodyParams, "rotors": Rotors, "camera": PinholeCamera, "sensing": Sensing,
    "landmarks": Landmarks, "imu": ImuNoise, "telemetry": Telemetry, "flight_controller": FcParams,
    "clock": Clock, "render": RenderSettings, "frames": FrameOutput, "ground": Ground, "zenoh": ZenohSettings,
    "mavlink": MavlinkSettings,
}


def load_plant_config(path: str | Path | None, case_path: str | Path | None = None) -> PlantConfig:
    """Load ``path`` (None: all defaults) and optionally a case for the world and start pose."""
    data = load_toml(path) if path else {}
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {unknown}; allowed: {sorted(_TABLES)}")
    values = {name: build(cls, data[name], name) for name, cls in _TABLES.items() if name in data}
    config = PlantConfig(**values)
    if case_path:
        case = load_case(case_path)
        config = dataclasses.replace(
            config, vehicle=case.vehicle, rotors=case.rotors, camera=case.camera, sensing=case.sensing,
            landmarks=case.landmarks, start=case.start, seed=case.info.seed, case_name=case.info.name,
        )
    fc = dataclasses.replace(config.flight_controller, mass_kg=config.vehicle.mass_kg, gravity_m_s2=config.vehicle.gravity_m_s2)
    return dataclasses.replace(config, flight_controller=fc)
