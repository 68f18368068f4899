"""``sitl-plant`` configuration (``configs/plant.toml``), strictly loaded.

Tables: the physical world (:mod:`sitl_plant.world`: ``[vehicle]``,
``[rotors]``, ``[camera]``, ``[sensing]``, ``[landmarks]``, an optional
``[start]`` pose and ``[scenario]`` name and seed), plus ``[imu]``,
``[telemetry]``, ``[gcs_telemetry]``, ``[flight_controller]``, ``[clock]``, ``[render]``,
``[frames]``, ``[ground]``, ``[zenoh]``, ``[mavlink]`` and ``[gps]``. A case file given
with ``--case`` replaces the world tables (its ``[goal]``, ``[controller]``,
``[level]`` and ``[timing]`` are the companion's and the harness's, and are
not read here). With a start pose the vehicle is held there until it is armed
in OFFBOARD; without one it stands disarmed on the ground below Point A.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ibvs_common.camera_stream import CameraStream
from ibvs_common.camera_stream import check_stream_settings
from ibvs_common.mavlink_url import check_url
from ibvs_common.process import flag_overrides
from ibvs_common.tomlconfig import ConfigError, build, load_toml, load_toml_with_base
from sitl_plant.camera import PinholeCamera
from sitl_plant.flight_controller import FcParams
from sitl_plant.imu import ImuNoise
from sitl_plant.personality import personality_of
from sitl_plant.render import RenderSettings
from sitl_plant.rigid_body import RigidBodyParams
from sitl_plant.wind import WindSettings
from sitl_plant.world import WORLD_TABLES, Clutter, Landmarks, Pose, Rotors, Scenario, Sensing, World

__all__ = ["Telemetry", "GcsTelemetry", "GpsSettings", "Clock", "FrameOutput", "Ground", "ZenohSettings", "MavlinkSettings", "PlantConfig", "load_plant_config", "with_world", "with_autopilot_rules"]


@dataclass(frozen=True)
class Telemetry:
    """Stream rates (Hz, sim time) of a link. ATTITUDE_QUATERNION and HIGHRES_IMU go at
    ``imu_rate_hz``, ATTITUDE (Euler angles: for ground stations; a companion closes its loop on
    the other two) at ``attitude_rate_hz``, capped at the IMU rate; LOCAL_POSITION_NED and GLOBAL_POSITION_INT at ``position_rate_hz``; SYS_STATUS,
    EXTENDED_SYS_STATE and GPS_RAW_INT at ``status_rate_hz``; HEARTBEAT, SYSTEM_TIME, TIMESYNC and
    HOME_POSITION at ``heartbeat_rate_hz``. ``[telemetry]`` is the onboard links' (the companion
    closes its loop on HIGHRES_IMU), ``[gcs_telemetry]`` the ground-station links'. A client's
    SET_MESSAGE_INTERVAL changes one message on its own link."""

    imu_rate_hz: float = 1000.0
    attitude_rate_hz: float = 100.0
    position_rate_hz: float = 50.0
    status_rate_hz: float = 2.0
    heartbeat_rate_hz: float = 1.0

    def __post_init__(self) -> None:
        if min(self.imu_rate_hz, self.attitude_rate_hz, self.position_rate_hz, self.status_rate_hz, self.heartbeat_rate_hz) <= 0:
            raise ValueError("rates must be > 0")


@dataclass(frozen=True)
class GcsTelemetry(Telemetry):
    """A ground station's rates: ~100 messages/s in all (PX4 sends its GCS link ~20 Hz attitude)."""

    imu_rate_hz: float = 20.0
    attitude_rate_hz: float = 20.0
    position_rate_hz: float = 10.0
    status_rate_hz: float = 1.0


@dataclass(frozen=True)
class Clock:
    """``lockstep`` or ``realtime``; physics/control step (s, whole ms); the longest lockstep wait
    for a setpoint (s, wall) and what follows one longer: ``realtime`` pacing until answers resume,
    or ``end`` the run (exit code 4, the reason logged and sent as a STATUSTEXT and plant event).
    The flight controller's clock (every MAVLink stamp, TIMESYNC, CAMERA_TRIGGER and frames
    stamped ``fcu``) reads ``fc_offset_s + (1 + fc_drift_ppm 1e-6) t`` at sim time ``t``: a
    flight controller booted long before, whose crystal runs fast or slow (0, 0: sim time)."""

    mode: Literal["lockstep", "realtime"] = "realtime"
    step_s: float = 0.001
    lockstep_timeout_s: float = 0.1
    lockstep_timeout_action: Literal["realtime", "end"] = "realtime"
    fc_offset_s: float = 0.0
    fc_drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError("mode must be 'lockstep' or 'realtime'")
        ms = self.step_s * 1000.0
        if not 0 < self.step_s <= 0.1 or abs(ms - round(ms)) > 1e-9:
            raise ValueError("step_s must be a whole number of milliseconds in 1-100 (setpoints are stamped in ms)")
        if not 0 < self.lockstep_timeout_s <= 60:
            raise ValueError("lockstep_timeout_s must be in (0, 60] s")
        if self.lockstep_timeout_action not in ("realtime", "end"):
            raise ValueError("lockstep_timeout_action must be 'realtime' or 'end'")
        if not (0 <= self.fc_offset_s <= 1e6 and abs(self.fc_drift_ppm) <= 1000):
            raise ValueError("fc_offset_s must be in 0-1e6 s (time_boot_ms is 32 bits) and fc_drift_ppm within +-1000")


@dataclass(frozen=True)
class FrameOutput:
    """How frames go out: ``raw`` or ``jpeg`` on ``<ns>/camera/image``, or ``ros2``: the ROS 2
    topic ``ros2_topic`` over rmw_zenoh as ``ros2_format`` (an Image encoding such as mono8 or
    rgb8, or jpeg / png: a CompressedImage on ``<ros2_topic>/compressed``), with its
    ``camera_info`` (see ibvs_common.camera_stream). ``stamps``: each frame's exposure time on the
    flight controller's clock (``fcu``), or on this computer's ``CLOCK_MONOTONIC`` when the frame
    is taken (``monotonic``, as a camera driver on the companion computer stamps it; the realtime
    clock only)."""

    encoding: Literal["raw", "jpeg", "ros2"] = "raw"
    jpeg_quality: int = 95
    stamps: Literal["fcu", "monotonic"] = "fcu"
    ros2_topic: str = "/camera/image_raw"
    ros2_format: str = "mono8"
    ros2_domain_id: int = 0

    def __post_init__(self) -> None:
        check_stream_settings(self.encoding, self.ros2_domain_id, self.ros2_format)
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError("jpeg_quality must be in 1-100")
        if self.stamps not in ("fcu", "monotonic"):
            raise ValueError("stamps must be fcu or monotonic")
        self.stream("ibvs")  # a bad topic name is a config error

    def stream(self, namespace: str) -> CameraStream:
        """Where the frames go and how they are encoded."""
        if self.encoding == "ros2":
            return CameraStream.of_ros2_topic(self.ros2_topic, self.ros2_domain_id, ros2_format=self.ros2_format)
        return CameraStream.of_namespace(namespace, self.encoding)


@dataclass(frozen=True)
class Ground:
    """Height of the centre of mass above the ground when standing on the gear (m)."""

    gear_height_m: float = 0.1


@dataclass(frozen=True)
class ZenohSettings:
    """Zenoh session: key namespace, mode (peer/client/router), endpoints, and a Zenoh JSON5
    ``config_file`` read first (TLS/mTLS, access control; see docs/security.md). Scouting is always off."""

    namespace: str = "ibvs"
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    config_file: str = ""


@dataclass(frozen=True)
class MavlinkSettings:
    """pymavlink connection strings and an optional signing key file.

    ``autopilot``: the flight stack the plant plays (:mod:`sitl_plant.personality`): ``px4``
    or ``ardupilot`` (ArduCopter's heartbeat, modes, GUIDED_NOGPS rules and stream requests).
    ``urls``: onboard links (the companion), telemetry at ``[telemetry]`` rates; ``gcs_urls``:
    ground-station links at ``[gcs_telemetry]`` rates. The defaults are PX4 SITL's: the onboard
    link sends to UDP 14540 (MAVSDK's and MAVROS's ``udpin://:14540``, and ibvs-companion's
    default), the ground-station link to UDP 14550 (QGroundControl's auto-connect). Messages are
    routed between links as a flight controller routes them (see :mod:`sitl_plant.mavlink_server`).
    Signing as the companion's (:class:`companion.config.MavlinkConfig`): one key and one replay
    guard for all links; the default state file is ``~/.local/state/ibvs-sitl/signing-plant-HASH.json``.
    """

    urls: tuple[str, ...] = ("udpout:127.0.0.1:14540",)
    gcs_urls: tuple[str, ...] = ("udpout:127.0.0.1:14550",)
    signing_key_file: str = ""
    signing_state_file: str = ""
    signing_unsigned: tuple[str, ...] = ()
    autopilot: Literal["px4", "ardupilot"] = "px4"

    def __post_init__(self) -> None:
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError("autopilot must be px4 or ardupilot")
        if not self.urls and not self.gcs_urls:
            raise ValueError("at least one MAVLink URL is needed")
        for url in (*self.urls, *self.gcs_urls):
            check_url(url)


@dataclass(frozen=True)
class GpsSettings:
    """The simulated GPS: ground truth as WGS-84 around ``origin`` (deg, deg, m AMSL), flat-earth
    (metres from the origin, good to ~1 mm within 1 km), no noise; home is the origin. PX4 SITL's
    default home (Zurich) by default. Clients such as MAVSDK and QGroundControl want a global
    position and a home before they call a vehicle ready."""

    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (-90.0 < self.origin_lat_deg < 90.0 and -180.0 <= self.origin_lon_deg <= 180.0):
            raise ValueError("origin_lat_deg must be in (-90, 90) and origin_lon_deg in [-180, 180]")


@dataclass(frozen=True)
class PlantConfig:
    vehicle: RigidBodyParams = field(default_factory=RigidBodyParams)
    rotors: Rotors = field(default_factory=lambda: World().rotors)
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    sensing: Sensing = field(default_factory=Sensing)
    landmarks: Landmarks = field(default_factory=lambda: World().landmarks)
    imu: ImuNoise = field(default_factory=ImuNoise)
    telemetry: Telemetry = field(default_factory=Telemetry)
    gcs_telemetry: GcsTelemetry = field(default_factory=GcsTelemetry)
    flight_controller: FcParams = field(default_factory=FcParams)
    clock: Clock = field(default_factory=Clock)
    render: RenderSettings = field(default_factory=RenderSettings)
    frames: FrameOutput = field(default_factory=FrameOutput)
    ground: Ground = field(default_factory=Ground)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    mavlink: MavlinkSettings = field(default_factory=MavlinkSettings)
    gps: GpsSettings = field(default_factory=GpsSettings)
    start: Pose | None = None
    scenario: Scenario = field(default_factory=Scenario)
    wind: WindSettings = field(default_factory=WindSettings)
    clutter: Clutter = field(default_factory=Clutter)

    @property
    def seed(self) -> int:
        return self.scenario.seed


_TABLES = {
    **WORLD_TABLES, "scenario": Scenario, "imu": ImuNoise, "telemetry": Telemetry, "gcs_telemetry": GcsTelemetry, "flight_controller": FcParams,
    "clock": Clock, "render": RenderSettings, "frames": FrameOutput, "ground": Ground, "zenoh": ZenohSettings,
    "mavlink": MavlinkSettings, "gps": GpsSettings,
}


def load_plant_config(path: str | Path | None, case_path: str | Path | None = None,
                      overrides: dict[str, dict] | None = None) -> PlantConfig:
    """Load ``path`` (None: all defaults) with ``overrides`` (``{table: {key: value}}``, the command
    line's: None values change nothing) on top; a case file's world tables and ``[case]`` name and
    seed replace the file's. Raises :class:`ConfigError` naming the bad table or key."""
    data = load_toml(path) if path else {}
    for name, table in flag_overrides(overrides or {}).items():
        data[name] = {**data.get(name, {}), **table}
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {unknown}; allowed: {sorted(_TABLES)}")
    values = {name: build(cls, data[name], name) for name, cls in _TABLES.items() if name in data}
    config = PlantConfig(**values)
    if config.frames.stamps == "monotonic" and config.clock.mode == "lockstep":
        raise ConfigError(f"{path}: [frames] stamps = \"monotonic\" needs [clock] mode = \"realtime\" (in lockstep the wall "
                          "clock does not follow sim time)")
    if case_path:
        case = load_toml_with_base(case_path, "case")
        return with_world(config, World.from_case(case), World.scenario_of_case(case))
    return with_world(config, World(vehicle=config.vehicle, rotors=config.rotors, camera=config.camera, sensing=config.sensing,
                                    landmarks=config.landmarks, start=config.start, wind=config.wind), config.scenario)


def with_autopilot_rules(config: PlantConfig) -> PlantConfig:
    """``config`` with its flight controller following the played stack's offboard rules: for
    ``ardupilot``, GUIDED_NOGPS needs no stream and a 3 s target loss (GUID_TIMEOUT) holds level."""
    rules = personality_of(config.mavlink.autopilot).fc_rules
    if not rules:
        return config
    return dataclasses.replace(config, flight_controller=dataclasses.replace(config.flight_controller, **rules))


def with_world(config: PlantConfig, world: World, scenario: Scenario) -> PlantConfig:
    """``config`` flying ``world`` (its tables and start pose replace the config's); the emulated
    flight controller's mass and gravity follow the vehicle's."""
    fc = dataclasses.replace(config.flight_controller, mass_kg=world.vehicle.mass_kg, gravity_m_s2=world.vehicle.gravity_m_s2)
    return dataclasses.replace(config, vehicle=world.vehicle, rotors=world.rotors, camera=world.camera, sensing=world.sensing,
                               landmarks=world.landmarks, start=world.start, wind=world.wind, clutter=world.clutter,
                               scenario=scenario,
                               flight_controller=fc)
