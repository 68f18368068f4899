"""A SITL run across containers (``docker/compose.yaml``): the recorder, the harness's side of it.

``ibvs-sitl record CASE DIR`` does what ``ibvs-sitl run`` does around its two
processes, for containers that compose starts: it writes the two configs into
the run folder ``DIR`` (the other containers addressed by service name: the
plant listens for MAVLink on UDP 14540, the companion sends to
``plant:14540``; both are Zenoh clients of the router that the recorder itself
runs on TCP 7447, as ``ibvs-sitl run --zenoh-router`` does), subscribes, and
only then reports itself healthy so that compose starts the plant and then the
companion. It waits for the release and the case's duration (or
``--duration``) and writes ``summary.json``, ``figure.png``, ``telemetry.npz``
and ``bag/`` into ``DIR`` (the companion writes ``companion.tlog`` there), healthy and routing
Zenoh until they are written. Its exit ends the compose run.
"""

from __future__ import annotations

import dataclasses as dc
import shutil
import time
from pathlib import Path

from ibvs_common.health import StatusFile, kept_fresh
from ibvs_common.zenoh_session import open_session
from ibvs_sitl.case import load_case, with_output
from ibvs_sitl.orchestrator import Observer, finish_run, observe, wait_for_run, write_configs
from ibvs_sitl.run_configs import companion_config_for, plant_config_for

__all__ = ["prepare", "record", "MAVLINK_PORT", "ZENOH_PORT", "NAMESPACE"]

MAVLINK_PORT = 14540
ZENOH_PORT = 7447
NAMESPACE = "ibvs"
_START_TIMEOUT_S = 180.0


def prepare(case_path: str | Path, folder: Path, plant_host: str = "plant", router_host: str = "recorder",
            output_mode: str | None = None, realtime: bool = False) -> tuple[Path, Path]:
    """Write ``plant.toml`` and ``companion.toml`` for containers into ``folder`` (created)."""
    case = load_case(case_path) if output_mode is None else with_output(load_case(case_path), output_mode)
    folder.mkdir(parents=True, exist_ok=True)
    plant = plant_config_for(case, realtime=realtime)
    companion = companion_config_for(case, realtime=realtime)
    plant = dc.replace(
        plant, mavlink=dc.replace(plant.mavlink, urls=(f"udpin:0.0.0.0:{MAVLINK_PORT}",), gcs_urls=()),
        zenoh=dc.replace(plant.zenoh, mode="client", listen=(), connect=(f"tcp/{router_host}:{ZENOH_PORT}",), namespace=NAMESPACE))
    companion = dc.replace(
        companion, mavlink=dc.replace(companion.mavlink, url=f"udpout:{plant_host}:{MAVLINK_PORT}"),
        zenoh=dc.replace(companion.zenoh, mode="client", listen=(), connect=(f"tcp/{router_host}:{ZENOH_PORT}",), namespace=NAMESPACE))
    for stale in ("summary.json", "figure.png", "telemetry.npz", "companion.tlog"):
        (folder / stale).unlink(missing_ok=True)
    shutil.rmtree(folder / "bag", ignore_errors=True)
    return write_configs(case, case_path, plant, companion, folder)


def record(case_path: str | Path, folder: Path, duration_s: float | None = None, status_file: str | None = None,
           plant_host: str = "plant", router_host: str = "recorder", output_mode: str | None = None, realtime: bool = False) -> dict:
    """Prepare the run folder, route and observe the run until the case's duration after the
    release, write the run folder's results; returns the summary."""
    case = load_case(case_path) if output_mode is None else with_output(load_case(case_path), output_mode)
    prepare(case_path, folder, plant_host, router_host, output_mode, realtime)
    duration = duration_s if duration_s is not None else case.info.duration_s
    status = StatusFile(status_file, "ibvs-sitl record")
    started = time.perf_counter()
    with open_session("router", listen=[f"tcp/0.0.0.0:{ZENOH_PORT}"]) as session:
        obs: Observer = observe(session, NAMESPACE, plant_config_for(case, realtime=realtime).frames)

        def check() -> None:
            status.update(state="released" if obs.release_time_s() is not None else "waiting",
                          sim_time_s=round(obs.latest_time_s(), 3))

        check()
        t0, wall = wait_for_run(obs, duration, started, check, start_timeout_s=_START_TIMEOUT_S)
        # healthy and routing until the files are written: the pair flies on until this exits
        with kept_fresh(status, state="writing", sim_time_s=round(obs.latest_time_s(), 3)):
            return finish_run(case, obs, t0, duration, wall, case.timing.output_mode, folder)
