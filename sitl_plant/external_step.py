"""One physics step under an external flight controller's rotors (ArduPilot's JSON backend, PX4's
HIL backend), with what the step publishes on Zenoh: the frame due, the step record, the truth
pose at its rate, and the plant's events."""

from __future__ import annotations

import dataclasses
import logging
import time

from ibvs_common.image_wire import Frame
from sitl_plant.plant import Plant
from sitl_plant.step_record import step_row

__all__ = ["step_under"]


def step_under(plant: Plant, camera, thrust_n: float, torque_nm, truth_every: int, log: logging.Logger) -> Frame | None:
    """Advance ``plant`` one step under ``thrust_n`` (N, +z body) and ``torque_nm`` (N m, FLU);
    ``camera`` is the process's :class:`sitl_plant.camera_publisher.CameraPublisher`. Returns the
    frame published at this step, if one was due."""
    plant.release_if_spun_up(thrust_n)  # before the frame: the release restarts the camera's clock
    frame = None
    if plant.frame_due():
        taken_ns = time.monotonic_ns()  # for frames stamped as a camera driver on the companion stamps them
        frame = plant.render()
        if plant.config.frames.stamps == "monotonic":
            frame = dataclasses.replace(frame, stamp_ns=taken_ns)
        camera.publish_frame(frame)
    began_s, state = plant.time_s, plant.state
    plant.advance_external(thrust_n, torque_nm)
    camera.record_step(step_row(began_s, state, plant), truth_every)
    if plant.k % truth_every == 0:
        camera.publish_truth(plant)
    for text in plant.fc.events:
        log.info("event: %s", text)
        camera.publish_event(plant.time_us, text)
    plant.fc.events.clear()
    return frame
