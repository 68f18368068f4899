"""In-process closed loop: the plant's core and the daemon's control step, stepped together, no I/O.

The same objects the two processes run, in one loop at the case's physics
period (1 ms), the companion stepped at its control rate (``[timing]
control_rate_hz``; by default 250 Hz for body rates, every step for torque,
:func:`ibvs_sitl.case.for_output`):

* the plant (:class:`sitl_plant.plant.Plant`): rigid body, mixer, IMU, ground,
  and its emulated flight controller with the offboard rules and the rate loop;
  it holds the vehicle at the case's start until it is armed in OFFBOARD;
* the companion's :class:`~companion.control_step.ControlStep` with the
  config the orchestrator would give the daemon
  (:func:`~ibvs_sitl.run_configs.companion_config_for`): start-up (stream,
  OFFBOARD, arm), failsafes, eq. 56 or the level mode, the setpoint mapping.

What differs from the two-process run: frames are the landmark projections
with Gaussian point noise (``sensing.noise_px``, seeded) instead of rendered
images and blob detection; setpoints and telemetry are not rounded to
MAVLink's float32; the attitude is the plant's truth. A frame with a
landmark out of view is rejected, as the daemon would. Time 0 of the
:class:`~ibvs_sitl.trajectory.Trajectory` is the release from the hold.
Deterministic for a given case.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from companion.config import CompanionConfig
from companion.control_step import ControlStep, ImuSample
from ibvs_common.frames import frd_to_flu
from companion.setpoints import RateCommand, TorqueCommand
from companion.vision import PointMeasurement
from ibvs_sitl.case import Case, for_output
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.trajectory import Trajectory
from sitl_plant.flight_controller import Mode, RateSetpoint, TorqueSetpoint
from sitl_plant.plant import Plant

__all__ = ["simulate"]

_RELEASE_TIMEOUT_S = 10.0


def _setpoint(command: RateCommand | TorqueCommand) -> RateSetpoint | TorqueSetpoint:
    """What the plant's MAVLink adapter makes of the command (FRD on the wire -> FLU)."""
    if isinstance(command, RateCommand):
        return RateSetpoint(frd_to_flu(command.rates_frd_rad_s), command.thrust_norm)
    return TorqueSetpoint(frd_to_flu(command.torque_frd_norm), command.thrust_norm)


def _request(plant: Plant, what: str) -> bool:
    """A companion request answered by the plant's flight controller, as over MAVLink."""
    fc, quat = plant.fc, plant.state.quat
    if what == "offboard":
        return fc.request_mode(Mode.OFFBOARD, plant.time_s, quat).accepted
    if what == "arm":
        return fc.request_arm(True, force=False, landed=plant.landed()).accepted
    if what == "heartbeat":  # the heartbeat itself is read every step
        return True
    return fc.request_land(quat).accepted


def simulate(case: Case, progress: Callable[[float], None] | None = None, output_mode: str = "rates",
             camera_stall: tuple[float, float] | None = None, companion: CompanionConfig | None = None) -> Trajectory:
    """Run ``case`` for its duration after the release; ``progress(sim_time_s)`` about once per sim second.

    ``camera_stall = (start, length)`` (s, the start after the release): no frames for that long, as
    the plant's ``SIM_CAM_STALL_S`` does; ``companion``: its config instead of the case's."""
    case = for_output(case, output_mode)
    plant = Plant(plant_config_for(case))
    control = ControlStep(companion or companion_config_for(case, output_mode=output_mode))
    stall_start_us = None if camera_stall is None else int(round(camera_stall[0] * 1e6))
    control_steps = case.timing.control_steps
    camera, landmarks = case.camera, case.landmarks.array
    rng = np.random.default_rng(case.info.seed)
    latest: PointMeasurement | None = None
    rejected, version = False, 0
    rec = {k: [] for k in ("t", "p", "q", "s", "thrust", "torque", "sat")}
    img_t, img_pts = [], []
    taken = dropped = done = 0
    diverged = False
    t0_us: int | None = None
    end_us = None
    step_us, record_every = int(round(plant.step_s * 1e6)), case.timing.record_every
    now_us = plant.time_us
    while end_us is None or now_us < end_us:
        if stall_start_us is not None and t0_us is not None and now_us - t0_us >= stall_start_us:
            plant.stall_camera(camera_stall[1])
            stall_start_us = None
        if plant.frame_due():
            pixels = camera.observe(landmarks, plant.state.position_m, plant.state.quat, case.sensing.noise_px, rng)
            if t0_us is not None:
                taken += 1
            if np.all(camera.in_view(pixels)):
                latest, rejected, version = PointMeasurement(camera.to_normalized(pixels), now_us * 1000), False, version + 1
            else:
                rejected = True
                dropped += t0_us is not None
        if plant.k % control_steps == 0:  # the companion's step at the control rate; the FC holds its setpoint between
            now_s = plant.time_s
            # an in-process FC never goes silent; its "heartbeat" every step tells its mode and armed state
            control.supervisor.on_fcu_heartbeat(now_s, plant.fc.mode == Mode.OFFBOARD, plant.fc.armed)
            imu = ImuSample(now_us, plant.imu_sample.gyro_rad_s, plant.imu_sample.accel_m_s2)
            result = control.step(imu, plant.reported_quat, latest, rejected, version)
            for what in result.requests:
                control.supervisor.on_ack(what, _request(plant, what), now_s)
            if result.new_features is not None and t0_us is not None:
                img_t.append((now_us - t0_us) * 1e-6)
                img_pts.append(result.new_features.points)
            if result.command is not None:
                plant.fc.on_setpoint(_setpoint(result.command), now_s)
        saturated_before = plant.saturated_steps
        plant.advance()
        now_us = plant.time_us
        if t0_us is None:
            if plant.release_time_us is None:
                if plant.time_s > _RELEASE_TIMEOUT_S:
                    raise RuntimeError(f"{case.info.name}: not released (armed in OFFBOARD) within {_RELEASE_TIMEOUT_S:g} s; "
                                       f"companion state {control.supervisor.state.value}")
                continue
            t0_us = plant.release_time_us
            end_us = t0_us + int(round(case.info.duration_s * 1e6))
        k = (now_us - t0_us) // step_us
        if k % record_every == 0:
            rec["t"].append((now_us - t0_us) * 1e-6)
            rec["p"].append(plant.state.position_m)
            rec["q"].append(plant.state.quat)
            rec["s"].append(control.s_star if control.view_s is None else control.view_s)
            rec["thrust"].append(plant.last_thrust_n)
            rec["torque"].append(plant.last_torque_nm)
            rec["sat"].append(plant.saturated_steps > saturated_before)
        done += 1
        x, y, z = plant.state_floats[0:3]
        if not (abs(x) <= 1e3 and abs(y) <= 1e3 and abs(z) <= 1e3):  # NaN fails every comparison
            diverged = True
            break
        if progress is not None and k % 1000 == 0:
            progress(k * plant.step_s)

    desired = case.desired_features()
    return Trajectory(
        time_s=np.array(rec["t"]),
        position_m=np.array(rec["p"]),
        quat=np.array(rec["q"]),
        features=np.array(rec["s"]),
        thrust_n=np.array(rec["thrust"]),
        torque_nm=np.array(rec["torque"]),
        saturated=np.array(rec["sat"], dtype=bool),
        image_time_s=np.array(img_t),
        image_points=np.array(img_pts),
        s_star=desired.s_star,
        goal_position_m=np.array(case.goal.position_m),
        goal_yaw_rad=case.goal.yaw_rad,
        control_steps=done,
        frames_taken=taken,
        frames_dropped=dropped,
        diverged=diverged or not plant.fc.armed,
        events=tuple(plant.fc.events),
    )
