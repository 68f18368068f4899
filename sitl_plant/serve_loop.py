"""The plant process's one serve loop, with the way it meets its flight controller as a strategy.

:func:`serve` opens Zenoh, lets the :class:`Backend` open its own endpoints, publishes the camera,
truth and events (:class:`~sitl_plant.camera_publisher.CameraPublisher`), and calls the backend's
:meth:`Backend.run_once` until the stop flag is set or ``duration_s`` of sim time has passed;
teardown is the :class:`~contextlib.ExitStack`'s, in reverse order of opening. The backends:
the plant as the flight controller over MAVLink (:class:`sitl_plant.server.MavlinkBackend`),
ArduPilot's JSON physics interface (:class:`sitl_plant.json_backend.ArduPilotJsonBackend`) and
PX4's simulator link (:class:`sitl_plant.px4_hil_backend.Px4HilBackend`).

Exit codes: 0 stopped or done, 3 an endpoint could not be opened, 4 the backend ended the run
(:class:`RunEnded`: e.g. a lockstep wait past ``lockstep_timeout_s`` with ``lockstep_timeout_action
= "end"``).
"""

from __future__ import annotations

import logging
from contextlib import ExitStack
from typing import Protocol

from ibvs_common.health import StatusFile
from ibvs_common.process import StopFlag
from ibvs_common.zenoh_session import open_session
from sitl_plant.camera_publisher import CameraPublisher
from sitl_plant.plant import Plant

__all__ = ["Backend", "RunEnded", "serve"]

log = logging.getLogger("sitl_plant")


class RunEnded(Exception):
    """A backend ends the run before its time, for the reason given (exit code 4)."""


class Backend(Protocol):
    """How the plant meets its flight controller."""

    def open(self, stack: ExitStack) -> None:
        """Open the backend's endpoints (their closing pushed on ``stack``); raise if one cannot be."""

    def start(self, camera: CameraPublisher, stop: StopFlag, report) -> str:
        """Ready to run; ``report()`` refreshes the status file while waiting. Returns what the
        start-up log line says of the backend."""

    def run_once(self) -> None:
        """One unit of work: an exchange, or one physics step."""

    def status(self) -> dict:
        """The backend's fields of the status file."""

    def finish(self) -> str:
        """What the stopping log line says of the backend."""


def serve(plant: Plant, backend: Backend, stop: StopFlag, duration_s: float | None = None,
          status_file: str | None = None) -> int:
    """Run ``backend`` on ``plant`` until ``stop`` or ``duration_s`` of sim time; the exit code.
    ``status_file`` is rewritten about once a second while the loop runs (a container's HEALTHCHECK
    reads it)."""
    config = plant.config
    status = StatusFile(status_file, "sitl-plant")

    def report() -> None:
        if status.due():
            status.update(sim_time_s=round(plant.time_s, 3), **backend.status())

    with ExitStack() as stack:
        try:
            z = config.zenoh
            session = stack.enter_context(open_session(z.mode, z.listen, z.connect, z.config_file))
            backend.open(stack)
        except Exception as exc:  # zenoh and sockets raise many types for a busy port
            log.error("cannot open endpoints: %s", exc)
            return 3
        camera = CameraPublisher(session, config)
        stack.callback(camera.flush_steps)
        what = backend.start(camera, stop, report)
        log.info("sitl-plant up: %s; zenoh=%s listen=%s connect=%s case=%s", what, config.zenoh.namespace,
                 ",".join(config.zenoh.listen), ",".join(config.zenoh.connect), config.scenario.name or "none")
        code = 0
        try:
            while not stop.requested and (duration_s is None or plant.time_s < duration_s):
                report()
                backend.run_once()
        except RunEnded as exc:
            log.error("run ended at t=%.3f s: %s", plant.time_s, exc)
            code = 4
        log.info("sitl-plant stopping at t=%.3f s: %s", plant.time_s, backend.finish())
    return code
