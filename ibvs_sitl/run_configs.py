"""The two processes' configs of a run, derived from one case: the case is parsed here, once.

:func:`plant_config_for` and :func:`companion_config_for` start from the SITL
pair's files (``configs/sitl/``, or others given) and put the case into them:
the plant gets the world and the start pose, the companion the target seen
from the goal, the camera, the landmark count, the controller gains and the
level mode. The orchestrator writes both into the run folder
(:func:`~ibvs_common.tomlconfig.to_toml`) and points each process at its file;
the in-process loop uses the same objects.
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

from companion.config import CompanionConfig, load_companion_config
from companion.detection import DetectionConfig
from ibvs_sitl.case import Case
from ibvs_sitl.shipped import SITL_COMPANION, SITL_PLANT
from sitl_plant.config import PlantConfig, load_plant_config, with_world
from sitl_plant.world import Scenario

__all__ = ["plant_config_for", "companion_config_for"]


def plant_config_for(case: Case, base: Path = SITL_PLANT, realtime: bool = False) -> PlantConfig:
    """The plant config of ``case``: ``base`` with the case's world, start pose, name and seed, and
    the ``[render]`` / ``[frames]`` keys the case sets."""
    config = with_world(load_plant_config(base), case.world, Scenario(case.info.name, case.info.seed))
    timing = case.timing
    telemetry = dc.replace(config.telemetry, imu_rate_hz=timing.setpoint_rate_hz)  # the companion answers each HIGHRES_IMU
    return dc.replace(config, telemetry=telemetry, clock=dc.replace(config.clock, step_s=timing.control_period_s,
                                                                    mode="realtime" if realtime else config.clock.mode),
                      render=dc.replace(config.render, **dict(case.picture.render)),
                      frames=dc.replace(config.frames, **dict(case.picture.frames)))


def companion_config_for(case: Case, base: Path = SITL_COMPANION, realtime: bool = False) -> CompanionConfig:
    """The companion config of ``case``: ``base`` (no environment) with the case's target, camera
    and lens, landmarks (count, or markers), controller, output mode, setpoint rate and frame encoding."""
    config = load_companion_config(base, environ={})
    desired = case.desired_features()
    cam = case.camera
    return dc.replace(
        config,
        target=dc.replace(config.target, s_star=tuple(float(v) for v in desired.s_star), z_star_m=desired.z_star_m,
                          a_star=desired.a_star, file=""),
        camera=dc.replace(config.camera, source="config", fx_px=cam.fx_px, fy_px=cam.fy_px, cx_px=cam.cx_px, cy_px=cam.cy_px,
                          width_px=cam.width_px, height_px=cam.height_px, offset_flu_m=cam.offset_flu_m,
                          distortion=cam.distortion, distortion_model=cam.distortion_model),
        detection=_detection_for(case, config.detection),
        zenoh=dc.replace(config.zenoh, **{k: v for k, v in case.picture.frames if k == "encoding"}),
        controller=case.controller,
        level=case.level,
        output=dc.replace(config.output, mode=case.timing.output_mode),
        clock=dc.replace(config.clock, lockstep=not realtime, control_rate_hz=case.timing.setpoint_rate_hz),
    )


def _detection_for(case: Case, detection: DetectionConfig) -> DetectionConfig:
    """The companion's ``[detection]``: the case's landmark count, and its markers if they are tags."""
    marks = case.landmarks
    if marks.tags:
        return dc.replace(detection, method="tags", family=marks.marker, tag_ids=marks.ids, point_count=len(marks.points_m))
    return dc.replace(detection, method="blobs", point_count=len(marks.points_m))
