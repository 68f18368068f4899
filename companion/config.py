"""``ibvs-companion`` configuration: ``configs/companion.toml``, environment, flags.

Precedence: command-line flags > environment variables > the file > defaults.
Environment variables are ``IBVS_<TABLE>_<KEY>`` in upper case, e.g.
``IBVS_MAVLINK_URL=udpout:127.0.0.1:14540`` or ``IBVS_OUTPUT_MODE=torque``;
their values are parsed as TOML values when they parse (numbers, lists,
booleans, quoted strings) and taken as plain strings otherwise.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from companion.controller import VirtualSpringGains
from companion.level import LevelSettings
from companion.tomlconfig import ConfigError, build, load_toml

__all__ = [
    "MavlinkConfig", "ZenohConfig", "CameraConfig", "DetectionConfig", "TargetConfig", "OutputConfig",
    "GravityConfig", "StartupConfig", "FailsafeConfig", "ClockConfig", "CompanionConfig", "load_companion_config",
    "LevelSettings",
]


@dataclass(frozen=True)
class MavlinkConfig:
    """Link to the flight controller (any pymavlink URL), our ids, the FCU's ids, optional signing key."""

    url: str = "udpout:127.0.0.1:14540"
    system_id: int = 1
    component_id: int = 191
    target_system: int = 1
    target_component: int = 1
    signing_key_file: str = ""


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session (scouting off) and the camera keys; ``encoding`` raw | jpeg | ros2."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    namespace: str = "ibvs"
    encoding: Literal["raw", "jpeg", "ros2"] = "raw"
    image_key: str = ""
    info_key: str = ""

    def __post_init__(self) -> None:
        if self.encoding not in ("raw", "jpeg", "ros2"):
            raise ValueError("encoding must be raw, jpeg or ros2")

    @property
    def image(self) -> str:
        return self.image_key or f"{self.namespace.strip('/')}/camera/image"

    @property
    def info(self) -> str:
        return self.info_key or f"{self.namespace.strip('/')}/camera/info"


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics (px) and plumb-bob distortion; ``source = "topic"`` takes them from ``<ns>/camera/info``."""

    source: Literal["config", "topic"] = "config"
    fx_px: float = 133.0
    fy_px: float = 133.0
    cx_px: float = 160.0
    cy_px: float = 120.0
    width_px: int = 320
    height_px: int = 240
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    offset_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.source not in ("config", "topic"):
            raise ValueError("source must be config or topic")


@dataclass(frozen=True)
class DetectionConfig:
    """Blob detection: the landmark count a frame must show, grey threshold, blob area bounds (px)."""

    point_count: int = 4
    threshold: int = 170
    min_area_px: int = 1
    max_area_px: int = 20000

    def __post_init__(self) -> None:
        if self.point_count < 3:
            raise ValueError("point_count must be >= 3")


@dataclass(frozen=True)
class TargetConfig:
    """Desired features ``s* = [x_n, y_n, a_n, alpha]`` and their scale (Z* m, a*), or a taught ``file``."""

    s_star: tuple[float, float, float, float] = (0.0025, -0.0175, 0.5, -0.13588217)
    z_star_m: float = 0.5
    a_star: float = 0.5686
    file: str = ""


@dataclass(frozen=True)
class OutputConfig:
    """``rates`` (SET_ATTITUDE_TARGET body rates + thrust) or ``torque`` (SET_ACTUATOR_CONTROL_TARGET).

    Normalization must match the flight controller: thrust 1.0 = ``thrust_max_n`` (N), actuator
    control 1.0 = ``torque_max_nm`` (N m, FRD roll/pitch/yaw), and its rate loop
    ``tau = rate_gain_nm_s (rate_sp - gyro)`` (N m per rad/s); sitl-plant's FC_* parameters.
    """

    mode: Literal["rates", "torque"] = "rates"
    thrust_max_n: float = 24.0
    torque_max_nm: tuple[float, float, float] = (2.0, 2.0, 0.5)
    rate_gain_nm_s: tuple[float, float, float] = (0.6, 0.6, 1.0)

    def __post_init__(self) -> None:
        if self.mode not in ("rates", "torque"):
            raise ValueError("mode must be rates or torque")
        if not self.thrust_max_n > 0 or min(self.torque_max_nm) <= 0 or min(self.rate_gain_nm_s) <= 0:
            raise ValueError("thrust_max_n, torque_max_nm and rate_gain_nm_s must be > 0")


@dataclass(frozen=True)
class GravityConfig:
    """Gravity direction from the FCU ``attitude`` or a ``complementary`` filter (gyro + accelerometer)."""

    source: Literal["attitude", "complementary"] = "attitude"
    accel_gain_1_s: float = 0.5

    def __post_init__(self) -> None:
        if self.source not in ("attitude", "complementary"):
            raise ValueError("source must be attitude or complementary")


@dataclass(frozen=True)
class StartupConfig:
    """Stream this long (s) before asking for OFFBOARD; arm after it is granted if ``arm``."""

    stream_before_offboard_s: float = 1.2
    arm: bool = True
    retry_s: float = 0.5


@dataclass(frozen=True)
class FailsafeConfig:
    """Feature age (s) for hold-level and for stop + LAND; FCU heartbeat timeout (s, wall)."""

    stale_hold_s: float = 0.2
    stale_land_s: float = 2.0
    fcu_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if not 0 < self.stale_hold_s < self.stale_land_s or not self.fcu_timeout_s > 0:
            raise ValueError("need 0 < stale_hold_s < stale_land_s and fcu_timeout_s > 0")


@dataclass(frozen=True)
class ClockConfig:
    """``lockstep = true``: before answering a step, wait up to ``frame_wait_s`` (wall) for the frame
    its CAMERA_TRIGGER announced, so a lockstep SITL run is deterministic."""

    lockstep: bool = False
    frame_wait_s: float = 0.5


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
    for table, values in overrides.items():
        tables[table].update({k: v for k, v in values.items() if v is not None})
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
    if config.target.file:
        target_path = Path(config.target.file)
        if path and not target_path.is_absolute():
            target_path = Path(path).parent / target_path
        taught = load_toml(target_path).get("target", {})
        config = dataclasses.replace(config, target=build(TargetConfig, {**taught, "file": str(target_path)}, "target"))
    return config
