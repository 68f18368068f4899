"""``ibvs-companion`` configuration: ``configs/companion.toml``, environment, flags.

Precedence: command-line flags > environment variables > the file > defaults.
Environment variables are ``IBVS_<TABLE>_<KEY>`` in upper case, e.g.
``IBVS_MAVLINK_URL=udpout:192.168.1.10:14580`` or ``IBVS_OUTPUT_MODE=torque``;
their values are parsed as TOML values when they parse (numbers, lists,
booleans, quoted strings) and taken as plain strings otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from companion.controller import VirtualSpringGains
from companion.detection import DetectionConfig
from companion.gravity import GravityConfig
from ibvs_common.camera_stream import CameraStream, check_stream_settings
from ibvs_common.intrinsics import CameraIntrinsics, check_distortion
from ibvs_common.process import flag_overrides
from companion.level import LevelSettings
from ibvs_common.mavlink_url import check_url
from companion.setpoints import OutputConfig
from companion.supervisor import FailsafeConfig, StartupConfig
from ibvs_common.tomlconfig import ConfigError, build, load_toml

__all__ = [
    "MavlinkConfig", "ZenohConfig", "CameraConfig", "DetectionConfig", "TargetConfig", "OutputConfig",
    "GravityConfig", "StartupConfig", "FailsafeConfig", "ClockConfig", "CompanionConfig", "load_companion_config",
    "LevelSettings",
]


@dataclass(frozen=True)
class MavlinkConfig:
    """Link to the flight controller (any pymavlink URL, see :mod:`ibvs_common.mavlink_url`), our ids,
    the FCU's ids, optional signing key. The default listens on UDP 14540, where PX4 SITL (and
    sitl-plant) send their onboard link, as MAVSDK's and MAVROS's defaults do.

    ``autopilot``: ``auto`` (from the FCU heartbeat's autopilot field), ``px4`` or ``ardupilot``
    (:mod:`companion.flight_stack`); ``stream_interval_us``: SET_MESSAGE_INTERVAL asked for
    HIGHRES_IMU and ATTITUDE_QUATERNION (on the first heartbeat, after an FCU restart and while the
    IMU stream is silent): -1 the stack's default (ArduPilot 4000 us, PX4 nothing), 0 nothing.

    Signing (:mod:`ibvs_common.signing`): ``signing_key_file`` (64 hex digits or a passphrase);
    ``signing_state_file`` where the replay guard persists ("" the default,
    ``~/.local/state/ibvs-sitl/signing-companion-HASH.json``); ``signing_unsigned`` message names
    accepted unsigned on the signed link (none by default)."""

    url: str = "udpin:0.0.0.0:14540"
    system_id: int = 1
    component_id: int = 191
    target_system: int = 1
    target_component: int = 1
    signing_key_file: str = ""
    signing_state_file: str = ""
    signing_unsigned: tuple[str, ...] = ()
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    stream_interval_us: int = -1

    def __post_init__(self) -> None:
        check_url(self.url)
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ValueError("autopilot must be auto, px4 or ardupilot")
        if self.stream_interval_us < -1:
            raise ValueError("stream_interval_us must be -1 (the flight stack's default), 0 (ask nothing) or > 0")


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session (scouting off) and the camera keys; ``encoding`` raw | jpeg | ros2;
    ``config_file`` a Zenoh JSON5 config read first (TLS/mTLS, access control; see docs/security.md).
    ros2: frames from the ROS 2 topic ``ros2_topic`` over rmw_zenoh (an Image, or a CompressedImage
    if it ends in ``/compressed``), intrinsics from ``ros2_info_topic`` (default: its
    ``camera_info``), ROS domain ``ros2_domain_id``."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    namespace: str = "ibvs"
    encoding: Literal["raw", "jpeg", "ros2"] = "raw"
    image_key: str = ""
    info_key: str = ""
    config_file: str = ""
    ros2_topic: str = "/camera/image_raw"
    ros2_info_topic: str = ""
    ros2_domain_id: int = 0

    def __post_init__(self) -> None:
        check_stream_settings(self.encoding, self.ros2_domain_id)
        self.camera_stream  # a bad ROS topic name is a config error

    @property
    def camera_stream(self) -> CameraStream:
        if self.encoding == "ros2":
            return CameraStream.of_ros2_topic(self.ros2_topic, self.ros2_domain_id, self.ros2_info_topic)
        return CameraStream.of_namespace(self.namespace, self.encoding, self.image_key, self.info_key)


@dataclass(frozen=True)
class CameraConfig(CameraIntrinsics):
    """Intrinsics (px, :class:`~ibvs_common.intrinsics.CameraIntrinsics`), the lens's distortion
    (``distortion_model`` ``plumb_bob``, ``rational_polynomial`` or the fisheye ``equidistant``, as
    ROS names them; :data:`~ibvs_common.intrinsics.DISTORTION_MODELS`) and the mounting offset
    (m, body FLU); ``source = "topic"`` takes intrinsics and distortion from ``<ns>/camera/info``."""

    source: Literal["config", "topic"] = "config"
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    distortion_model: str = "plumb_bob"
    offset_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.source not in ("config", "topic"):
            raise ValueError("source must be config or topic")
        check_distortion(self.distortion_model, self.distortion)
        if not all(map(math.isfinite, self.offset_flu_m)):
            raise ValueError("offset_flu_m must be finite")


@dataclass(frozen=True)
class TargetConfig:
    """Desired features ``s* = [x_n, y_n, a_n, alpha]`` and their scale (Z* m, a*), or a taught ``file``."""

    s_star: tuple[float, float, float, float] = (0.0025, -0.0175, 0.5, -0.13588217)
    z_star_m: float = 0.5
    a_star: float = 0.5686
    file: str = ""

    def __post_init__(self) -> None:
        if len(self.s_star) != 4 or not all(map(math.isfinite, self.s_star)) or not self.s_star[2] > 0:
            raise ValueError("s_star must be 4 finite values with a_n (the third) > 0")
        if not all(math.isfinite(v) and v > 0 for v in (self.z_star_m, self.a_star)):
            raise ValueError("z_star_m and a_star must be finite and > 0")


@dataclass(frozen=True)
class ClockConfig:
    """``lockstep = true``: before answering a step, wait up to ``frame_wait_s`` (wall) for the frame
    its CAMERA_TRIGGER announced, so a lockstep SITL run is deterministic. ``frame_stamps``: the
    camera stamps frames in the flight controller's clock (``fcu``, as sitl-plant does by default:
    the feature age is IMU time - exposure), on this computer's ``CLOCK_MONOTONIC`` (``companion``,
    as a V4L2 driver does: placed on the FC's clock by TIMESYNC, :mod:`companion.clock_sync`), or
    on a clock nobody can relate (``receipt``: age from when the step saw it).
    ``control_rate_hz``: setpoints at most this often (Hz, FC clock; ``inf``, the default: no cap,
    one per IMU sample at whatever rate the FC streams). A finite rate is also the rate the streams
    are asked at (unless ``[mavlink] stream_interval_us`` says otherwise); samples that come faster
    are not answered, except in lockstep, where every sample is."""

    lockstep: bool = False
    frame_wait_s: float = 0.5
    frame_stamps: Literal["fcu", "companion", "receipt"] = "fcu"
    control_rate_hz: float = math.inf

    def __post_init__(self) -> None:
        if self.frame_stamps not in ("fcu", "companion", "receipt"):
            raise ValueError("frame_stamps must be fcu, companion or receipt")
        if not (1 <= self.control_rate_hz <= 10_000 or self.control_rate_hz == math.inf):
            raise ValueError("control_rate_hz must be 1-10000 Hz, or inf (no cap: every IMU sample)")


@dataclass(frozen=True)
class CompanionConfig:
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    controller: VirtualSpringGains = field(default_factory=lambda: VirtualSpringGains(mass_kg=0.9))
    level: LevelSettings = field(default_factory=LevelSettings)
    output: OutputConfig = field(default_factory=OutputConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)
    startup: StartupConfig = field(default_factory=StartupConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)


_TABLES = {f.name: f.default_factory for f in dataclasses.fields(CompanionConfig)}


def _env_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _merged_tables(path: str | Path | None, environ: dict[str, str], overrides: dict[str, dict]) -> dict[str, dict]:
    data = load_toml(path) if path else {}
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {unknown}; allowed: {sorted(_TABLES)}")
    tables = {name: dict(data.get(name, {})) for name in _TABLES}
    for key, text in environ.items():
        if not key.startswith("IBVS_"):
            continue
        rest = key[5:].lower()
        table = next((t for t in _TABLES if rest.startswith(t + "_")), None)
        if table is None:
            raise ConfigError(f"environment variable {key}: no table {rest.split('_')[0]!r}")
        tables[table][rest[len(table) + 1:]] = _env_value(text)
    for table, values in flag_overrides(overrides).items():
        tables[table].update(values)
    return tables


def load_companion_config(path: str | Path | None = None, environ: dict[str, str] | None = None,
                          overrides: dict[str, dict] | None = None) -> CompanionConfig:
    """The companion configuration; raises :class:`ConfigError` naming the bad key."""
    tables = _merged_tables(path, os.environ if environ is None else environ, overrides or {})
    values = {}
    for name, factory in _TABLES.items():
        cls = type(factory())
        if name == "controller" and "mass_kg" not in tables[name]:
            tables[name]["mass_kg"] = 0.9
        values[name] = build(cls, tables[name], name)
    config = CompanionConfig(**values)
    if config.output.attitude_from_spring and min(config.controller.k_spring[:2]) <= 0:
        raise ConfigError("output.attitude_from_spring: needs controller.k_spring > 0 in roll and pitch "
                          f"(the tilt it sends is the torque over the spring), got {list(config.controller.k_spring)}")
    if config.target.file:
        target_path = Path(config.target.file)
        if path and not target_path.is_absolute():
            target_path = Path(path).parent / target_path
        taught = load_toml(target_path).get("target", {})
        config = dataclasses.replace(config, target=build(TargetConfig, {**taught, "file": str(target_path)}, "target"))
    return config
