"""A closed-loop SITL run as separate processes: sitl-plant + ibvs-companion, watched over Zenoh.

:func:`run_sitl` parses the case once, writes one complete config file per
process into the run folder (``plant.toml``, ``companion.toml``: the case's
world, target and controller, the free loopback ports, a namespace of the
run's own so runs in parallel never meet), starts each process with
``--config`` only, lockstep by default, and observes
``<ns>/truth/pose`` (50 Hz ground truth and counters), ``<ns>/truth/steps``
(every physics step), ``<ns>/companion/features``, ``<ns>/plant/events`` and
the camera frames. Case time 0 is the release: the plant holds the vehicle
at the case's start until the companion has it armed in OFFBOARD. The run
stops at the case's duration after that. The run folder gets both configs and
logs, ``companion.tlog`` (the companion's MAVLink link, both directions),
``telemetry.npz`` (every control step: truth, commanded and realised thrust
and torque, saturation, the setpoint; the features held; ``release_time_s``, the release in the
plant's clock), ``bag/`` (a ROS 2
bag in MCAP storage, :mod:`ibvs_sitl.mcap_log`), ``summary.json`` and
``figure.png``. Every process it started is ended on
success, failure and Ctrl-C, and a child that dies is reported with its exit
code and the last lines of its log.

Zenoh topology: peer to peer (the plant listens, the companion and the
observer connect) or, with ``zenoh_router``, a star around a router session
the orchestrator opens, the two processes in client mode.
"""

from __future__ import annotations

import dataclasses as dc
import json
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ibvs_common import topics
from ibvs_common.camera_stream import CameraStream
from ibvs_common.image_wire import FrameError
from ibvs_common.ros2_node import subscription_key
from ibvs_common.tomlconfig import ConfigError, to_toml
from ibvs_common.zenoh_session import open_session
from ibvs_sitl.ardupilot_sitl import arducopter_args, companion_for_ardupilot
from ibvs_sitl.case import Case, load_case, with_control_rate, with_output
from ibvs_sitl.child_process import ChildFailed, ChildProcess, free_port, stop_all
from ibvs_sitl.figure import write_figure
from ibvs_sitl.mcap_log import write_bag
from ibvs_sitl.metrics import summarize
from ibvs_sitl.px4_sitl import companion_for_px4, free_px4_instance, onboard_port, px4_command, simulator_port
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.shipped import SITL_COMPANION, SITL_PLANT
from ibvs_sitl.trajectory import Trajectory
from sitl_plant.config import FrameOutput
from sitl_plant.step_record import columns, decode_rows

__all__ = ["SitlOptions", "ChildFailed", "Observer", "RunFolderIncomplete", "run_sitl", "write_run_folder"]

_START_TIMEOUT_S = 90.0


@dataclass(frozen=True)
class SitlOptions:
    """How to run: output mode, duration override (s), control rate override (Hz), the CPU both
    lockstep processes run on (None: the last one this process may use; -1: wherever the OS puts
    them; lockstep's two processes take turns, so one CPU spares them cross-CPU wake-ups), real-time clock, Zenoh router, ground-station
    links of the plant (pymavlink URLs), the processes' log level, the flight stack the plant plays
    (``px4`` or ``ardupilot``; the companion finds out from the heartbeat), a real ArduCopter SITL
    binary to fly instead (:mod:`ibvs_sitl.ardupilot_sitl`; EKF3 or SITL truth attitude), or a real
    PX4 SITL build (:mod:`ibvs_sitl.px4_sitl`), a lockstep wait (s, wall) past which the plant ends
    the run (None: it paces by the wall clock until answers resume), ``section.name`` settings over
    the case file (``--set``), configs."""

    output_mode: str | None = None
    duration_s: float | None = None
    realtime: bool = False
    zenoh_router: bool = False
    gcs_urls: tuple[str, ...] = ()
    log_level: str = "INFO"
    flight_stack: str = "px4"
    ardupilot_bin: Path | None = None
    ardupilot_truth_attitude: bool = False
    px4_build: Path | None = None
    control_rate_hz: float | None = None
    cpu: int | None = None
    lockstep_timeout_s: float | None = None
    settings: tuple[tuple[str, Any], ...] = ()
    plant_config: Path = SITL_PLANT
    companion_config: Path = SITL_COMPANION


@dataclass
class Observer:
    """A run's Zenoh topics: truth (50 Hz JSON), step batches ((n, WIDTH) arrays), companion
    features, plant events, camera frames (payloads of the plant's camera ``stream``)."""

    stream: CameraStream = field(default_factory=lambda: CameraStream.of_namespace("ibvs", "raw"))
    truth: list = field(default_factory=list)
    steps: list = field(default_factory=list)
    features: list = field(default_factory=list)
    events: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_steps(self, sample) -> None:
        rows = decode_rows(sample.payload.to_bytes())
        with self.lock:
            self.steps.append(rows)

    def on_frame(self, sample) -> None:
        payload = sample.payload.to_bytes()
        with self.lock:
            self.frames.append(payload)

    def images(self, t0_s: float, t_end_s: float) -> list[tuple[int, np.ndarray]]:
        """(stamp ns, image) of the frames stamped in [t0_s, t_end_s]; undecodable ones are skipped."""
        with self.lock:
            payloads = list(self.frames)
        out = []
        for payload in payloads:
            try:
                frame = self.stream.decode(payload)
            except FrameError:
                continue
            if t0_s - 1e-9 <= frame.stamp_ns * 1e-9 <= t_end_s + 1e-9:
                out.append((frame.stamp_ns, frame.image))
        return out

    def subscriber(self, into: list) -> Callable:
        def on_sample(sample):
            data = json.loads(sample.payload.to_bytes())
            with self.lock:
                into.append(data)
        return on_sample

    def latest_time_s(self) -> float:
        with self.lock:
            return self.truth[-1]["time_us"] * 1e-6 if self.truth else -1.0

    def lockstep_note(self, since_s: float = -1.0) -> str | None:
        """What the plant last said of its lockstep link (its event) since ``since_s`` (sim s), or
        None if it said nothing."""
        with self.lock:
            said = [e["text"] for e in self.events if e["text"].startswith("lockstep") and e["time_us"] * 1e-6 >= since_s]
        return said[-1] if said else None

    def release_time_s(self) -> float | None:
        """When the plant let go of the vehicle (sim s), as the plant reports it."""
        with self.lock:
            released = self.truth[-1].get("release_time_us") if self.truth else None
        return None if released is None else released * 1e-6


def frames_stamped_by(truth: list[dict], t_ns: int) -> int:
    """How many frames the plant had published stamped at or before ``t_ns`` (the frames' stamps,
    ns), read off the first truth record of a later step (a frame goes out before its step's
    record, but a record sent while the plant holds a step may precede that step's frame): its
    count of frames published, less those of its recent frames' stamps that are later. The last
    record if none is later."""
    record = next((r for r in truth if r["time_us"] * 1000 > t_ns), truth[-1])
    return record["frames_published"] - sum(stamp > t_ns for stamp in record["recent_frame_stamps_ns"])


def _trajectory(case: Case, obs: Observer, t0: float, t_end: float) -> tuple[Trajectory, dict]:
    """The run between the release ``t0`` and ``t_end`` (sim s) at every control step, and extras:
    ``failsafe_events``, ``saturated_steps``, ``steps`` (the step columns of the window)."""
    with obs.lock:
        truth = [r for r in obs.truth if t0 - 1e-9 <= r["time_us"] * 1e-6 <= t_end + 1e-9]
        rows = np.concatenate(obs.steps) if obs.steps else np.zeros((0, 1))
        features = [f for f in obs.features if f["stamp_ns"] * 1e-9 >= t0 - 0.05]
        events = list(obs.events)
        first = next(r for r in obs.truth if r["time_us"] * 1e-6 >= t0 - 1e-9)
        all_truth = list(obs.truth)
    steps = columns(rows)
    window = (steps["time_s"] >= t0 - 1e-9) & (steps["time_s"] <= t_end + 1e-9)
    steps = {name: values[window] for name, values in steps.items()}
    desired = case.desired_features()
    t = steps["time_s"]
    used = [f for f in features if "s" in f]
    used_t = np.array([f["stamp_ns"] for f in used]) * 1e-9
    held = np.array([used[max(int(np.searchsorted(used_t, x, side="right")) - 1, 0)]["s"] for x in t]) if used else np.tile(desired.s_star, (len(t), 1))
    lo_ns, hi_ns = round(t0 * 1e9), round(t_end * 1e9)  # in integer ns, as the stamps: the release frame is at t0 exactly
    after = [f for f in used if lo_ns <= f["stamp_ns"] <= hi_ns]
    last = truth[-1]
    taken = frames_stamped_by(all_truth, hi_ns) - frames_stamped_by(all_truth, lo_ns - 1)
    position = steps["position_enu_m"]
    run = Trajectory(
        time_s=t - t0, position_m=position, quat=steps["quat_enu_flu"], features=held,
        thrust_n=steps["thrust_n"], torque_nm=steps["torque_flu_nm"], saturated=steps["saturated"] > 0.5,
        image_time_s=np.array([f["stamp_ns"] * 1e-9 - t0 for f in after]),
        image_points=np.array([f["points"] for f in after]), s_star=desired.s_star,
        goal_position_m=np.array(case.goal.position_m), goal_yaw_rad=case.goal.yaw_rad,
        control_steps=last["setpoints_received"] - first["setpoints_received"],
        frames_taken=taken,
        frames_dropped=taken - len(after),
        diverged=not (last["armed"] and np.all(np.isfinite(position)) and np.abs(position).max() < 1e3),
    )
    failsafes = [f"{e['time_us'] * 1e-6 - t0:.3f} s: {e['text']}" for e in events
                 if e["time_us"] * 1e-6 >= t0 and any(w in e["text"] for w in ("failsafe", "disarm", "touchdown", "fault"))]
    return run, {"failsafe_events": failsafes, "saturated_steps": last["saturated_steps"] - first["saturated_steps"],
                 "steps": steps, "features": [f for f in used if t0 - 1e-9 <= f["stamp_ns"] * 1e-9 <= t_end + 1e-9]}


_STEP_EXTRAS = ("velocity_enu_m_s", "omega_flu_rad_s", "commanded_thrust_n", "commanded_torque_flu_nm", "armed", "offboard",
                "setpoint_kind", "setpoint")
"""Step columns that telemetry.npz carries beside the :class:`Trajectory` fields (sitl_plant.step_record)."""


class RunFolderIncomplete(OSError):
    """The run ended but some of its files could not be written (a full or read-only disk): the
    summary is kept here, and every file that is missing is named."""

    def __init__(self, summary: dict, folder: Path, missing: list[str]):
        super().__init__(f"run folder {folder} incomplete: " + "; ".join(missing))
        self.summary, self.folder, self.missing = summary, folder, missing


def write_run_folder(case: Case, run: Trajectory, summary: dict, folder: Path, extra: dict | None = None) -> Path:
    """telemetry.npz (the run's fields and the ``extra`` arrays), summary.json and figure.png into
    ``folder``; each that cannot be written is left out (a partial file removed) and named in the
    :class:`RunFolderIncomplete` raised at the end."""
    desired = case.camera.normalized(case.landmarks.array, np.array(case.goal.position_m), case.goal.quat)
    title = f"{case.info.name} ({summary['output_mode']}): {case.info.description}"
    writers = {
        "telemetry.npz": lambda path: np.savez_compressed(path, **{f.name: getattr(run, f.name) for f in fields(run)}, **(extra or {})),
        "summary.json": lambda path: path.write_text(json.dumps(summary, indent=2) + "\n"),
        "figure.png": lambda path: write_figure(run, case.camera, desired, title, path),
    }
    missing = []
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderIncomplete(summary, folder, [f"{folder}: {exc.strerror or exc}"]) from exc
    for name, write in writers.items():
        try:
            write(folder / name)
        except OSError as exc:
            missing.append(f"{name}: {exc.strerror or exc}")
            (folder / name).unlink(missing_ok=True)
    if missing:
        raise RunFolderIncomplete(summary, folder, missing)
    return folder


def write_configs(case: Case, case_path: str | Path, plant, companion, folder: Path) -> tuple[Path, Path]:
    """The two processes' complete config files in ``folder``: (plant.toml, companion.toml)."""
    source = f"written by ibvs-sitl for {case.info.name} ({case_path}); every key is the process's whole configuration"
    paths = folder / "plant.toml", folder / "companion.toml"
    paths[0].write_text(to_toml(plant, f"sitl-plant config {source}"))
    paths[1].write_text(to_toml(companion, f"ibvs-companion config {source}"))
    return paths


def observe(session, namespace: str, frames: FrameOutput = FrameOutput()) -> Observer:
    """An :class:`Observer` of the run's truth, steps, features, events and frames on ``session``."""
    stream = frames.stream(namespace)
    obs = Observer(stream)
    session.declare_subscriber(topics.truth_pose(namespace), obs.subscriber(obs.truth))
    session.declare_subscriber(topics.truth_steps(namespace), obs.on_steps)
    image_key = subscription_key(stream.domain_id, stream.image, stream.image_type) if stream.encoding == "ros2" else stream.image
    session.declare_subscriber(image_key, obs.on_frame)
    session.declare_subscriber(topics.companion_features(namespace), obs.subscriber(obs.features))
    session.declare_subscriber(topics.plant_events(namespace), obs.subscriber(obs.events))
    return obs


def wait_for_run(obs: Observer, duration_s: float, started: float, check: Callable[[], None] = lambda: None,
                 progress: Callable[[float, float, float, str | None], None] | None = None,
                 start_timeout_s: float = _START_TIMEOUT_S) -> tuple[float, float]:
    """Wait for the release, then ``duration_s`` of sim time; returns (release sim time s, wall s since).
    ``check`` raises when a process died; no release within ``start_timeout_s`` raises ChildFailed."""
    t0 = None
    while True:
        check()
        if t0 is None:
            t0 = obs.release_time_s()
            if t0 is None and time.perf_counter() - started > start_timeout_s:
                raise ChildFailed("ibvs-companion", None, f"no release (armed in OFFBOARD) within {start_timeout_s:g} s")
            released_at = time.perf_counter()
        elif obs.latest_time_s() >= t0 + duration_s:
            return t0, time.perf_counter() - released_at
        elif progress is not None:
            sim = max(obs.latest_time_s() - t0, 0.0)
            progress(sim, duration_s, sim / max(time.perf_counter() - released_at, 1e-9), obs.lockstep_note())
        time.sleep(0.05)


def finish_run(case: Case, obs: Observer, t0: float, duration_s: float, wall_s: float, output_mode: str, folder: Path) -> dict:
    """The run's trajectory from the observer, its summary, and the run folder's files."""
    run, extra = _trajectory(case, obs, t0, t0 + duration_s)
    summary = summarize(run, case.info.name, wall_s, output_mode, case.controller_mode, case.timing.setpoint_rate_hz)
    summary["failsafe_events"] = extra["failsafe_events"]
    note = obs.lockstep_note(since_s=t0)
    if note is not None:  # the plant said its lockstep link was slow in flight (or fast again)
        summary["lockstep_link"] = note
    steps = extra["steps"]
    write_run_folder(case, run, summary, folder, {**{name: steps[name] for name in _STEP_EXTRAS}, "release_time_s": np.array(t0)})
    shutil.rmtree(folder / "bag", ignore_errors=True)
    cam = case.camera
    write_bag(folder / "bag", steps, extra["features"], obs.images(t0, t0 + duration_s),
              {"width": cam.width_px, "height": cam.height_px, "fx": cam.fx_px, "fy": cam.fy_px, "cx": cam.cx_px, "cy": cam.cy_px})
    return summary


def _wait_until_up(plant: ChildProcess, check: Callable[[], None], started: float) -> None:
    """Until ``plant`` has logged that its endpoints are open (its "sitl-plant up" line)."""
    while "sitl-plant up" not in plant.output():
        check()
        if time.perf_counter() - started > _START_TIMEOUT_S:
            raise ChildFailed("sitl-plant", None, f"not up within {_START_TIMEOUT_S:g} s\n{plant.tail()}")
        time.sleep(0.05)


def _placement(options: SitlOptions) -> set[int] | None:
    """The CPUs of a run's plant and companion (see :class:`SitlOptions`); None: no placement."""
    if options.realtime or options.ardupilot_bin is not None or options.px4_build is not None or options.cpu == -1:
        return None
    usable = sorted(os.sched_getaffinity(0))
    if options.cpu is not None:
        if options.cpu not in usable:
            raise ConfigError(f"--cpu {options.cpu}: this process may use CPUs {usable}")
        return {options.cpu}
    return {usable[-1]} if len(usable) > 1 else None


def run_sitl(case_path: str | Path, options: SitlOptions, out_root: Path,
             progress: Callable[[float, float, float, str | None], None] | None = None) -> tuple[dict, Path]:
    """Fly ``case_path`` with two processes; returns (summary, run folder). Raises ChildFailed."""
    case = load_case(case_path, options.settings)
    if options.control_rate_hz is not None:
        case = with_control_rate(case, options.control_rate_hz)
    if options.output_mode is not None:
        case = with_output(case, options.output_mode)
    duration = options.duration_s if options.duration_s is not None else case.info.duration_s
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(out_root) / f"{case.info.name}-{case.timing.output_mode}-{stamp}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ".writable").write_bytes(b"")
        (folder / ".writable").unlink()
    except OSError as exc:
        raise ConfigError(f"--out {out_root}: cannot write the run folder there: {exc.strerror or exc}") from exc
    namespace = f"sitl-{uuid.uuid4().hex[:10]}"
    mav_port, zenoh_port, observer_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM), free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    observer_endpoint = f"tcp/127.0.0.1:{observer_port}"
    plant = plant_config_for(case, options.plant_config, options.realtime)
    companion = companion_config_for(case, options.companion_config, options.realtime)
    plant = dc.replace(plant, mavlink=dc.replace(plant.mavlink, urls=(f"udpin:127.0.0.1:{mav_port}",), gcs_urls=options.gcs_urls,
                                                 autopilot=options.flight_stack))
    if options.lockstep_timeout_s is not None:
        plant = dc.replace(plant, clock=dc.replace(plant.clock, lockstep_timeout_s=options.lockstep_timeout_s,
                                                   lockstep_timeout_action="end"))
    companion = dc.replace(companion, mavlink=dc.replace(companion.mavlink, url=f"udpout:127.0.0.1:{mav_port}"))
    if options.zenoh_router:
        plant_zenoh = dc.replace(plant.zenoh, mode="client", listen=(), connect=(endpoint,))
        companion_zenoh = dc.replace(companion.zenoh, mode="client", listen=(), connect=(endpoint,))
        observer_conf = {"mode": "router", "listen": [endpoint]}
    else:
        # peers do not route for each other: the observer reaches the plant, the companion reaches
        # both, each connection made by the one who starts later so that no early sample is lost
        plant_zenoh = dc.replace(plant.zenoh, mode="peer", listen=(endpoint,), connect=())
        companion_zenoh = dc.replace(companion.zenoh, mode="peer", listen=(), connect=(endpoint, observer_endpoint))
        observer_conf = {"mode": "peer", "connect": [endpoint], "listen": [observer_endpoint]}
    plant = dc.replace(plant, zenoh=dc.replace(plant_zenoh, namespace=namespace))
    companion = dc.replace(companion, zenoh=dc.replace(companion_zenoh, namespace=namespace))
    ardupilot_args = None
    if options.ardupilot_bin is not None:
        json_port, base_port, fc_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
        relay_port = free_port(socket.SOCK_DGRAM)  # lockstep: ArduPilot's SERIAL0 goes through the plant
        companion = companion_for_ardupilot(companion, fc_port, lockstep=not options.realtime)
        (folder / "ardupilot").mkdir(exist_ok=True)
        ardupilot_args = arducopter_args(options.ardupilot_bin, folder, plant, json_port, base_port,
                                         fc_port if options.realtime else relay_port, options.ardupilot_truth_attitude,
                                         options.realtime, level=companion.level.enabled)
    px4 = None
    if options.px4_build is not None:
        instance = free_px4_instance()
        px4_relay_port = None if options.realtime else free_port(socket.SOCK_DGRAM)
        companion = companion_for_px4(companion, instance, px4_relay_port)
        px4 = px4_command(options.px4_build, folder, instance)
    plant_path, companion_path = write_configs(case, case_path, plant, companion, folder)
    py = sys.executable
    plant_args = [py, "-m", "sitl_plant.server", "--config", str(plant_path), "--log-level", options.log_level]
    if ardupilot_args is not None:
        plant_args += ["--physics-backend", "ardupilot-json", "--json-port", str(json_port)]
        if not options.realtime:
            plant_args += ["--relay-fc", f"udpin:127.0.0.1:{relay_port}", "--relay-companion", f"udpout:127.0.0.1:{fc_port}"]
    if px4 is not None:
        plant_args += ["--physics-backend", "px4-hil", "--hil-port", str(simulator_port(instance))]
        if options.realtime:  # PX4's lockstep is with the plant; the companion is paced by the wall clock
            plant_args += ["--clock", "realtime"]
        else:  # the companion in the lockstep too, through the plant's relay of PX4's onboard link
            plant_args += ["--clock", "lockstep", "--relay-fc", f"udpin:127.0.0.1:{onboard_port(instance)}",
                           "--relay-companion", f"udpout:127.0.0.1:{px4_relay_port}"]
    companion_args = [py, "-m", "companion.daemon", "--config", str(companion_path), "--tlog", str(folder / "companion.tlog"),
                      "--log-level", options.log_level]
    children: list[ChildProcess] = []
    started = time.perf_counter()

    def check() -> None:
        for child in children:
            child.check()

    try:
        with open_session(**observer_conf) as session:
            obs = observe(session, namespace, plant.frames)
            cpus = _placement(options)
            children.append(ChildProcess("sitl-plant", plant_args, folder / "plant.log", {}, cpus=cpus))
            if ardupilot_args is not None:  # the plant steps only when ArduPilot sends servo packets
                _wait_until_up(children[0], check, started)  # ArduPilot's first servo packet must find it
                children.append(ChildProcess("arducopter", ardupilot_args, folder / "ardupilot.log", {}, folder / "ardupilot"))
            if px4 is not None:  # the plant's clock moves once PX4 has connected
                time.sleep(1.0)
                children.append(ChildProcess("px4", px4[0], folder / "px4.log", px4[1], px4[2]))
            # the observer must see the plant before anything moves: only then start the companion
            while obs.latest_time_s() < 0:
                check()
                if time.perf_counter() - started > _START_TIMEOUT_S:
                    raise ChildFailed("sitl-plant", None, f"no truth on Zenoh within {_START_TIMEOUT_S:g} s\n"
                                      + "\n".join(child.tail() for child in children))
                time.sleep(0.02)
            children.append(ChildProcess("ibvs-companion", companion_args, folder / "companion.log", cpus=cpus))
            try:
                t0, wall = wait_for_run(obs, duration, started, check, progress)
            except ChildFailed as exc:
                if exc.code is not None:
                    raise
                raise ChildFailed("ibvs-companion", None, f"{exc.tail}\n{children[-1].tail()}") from None
            stop_all(reversed(children))
    finally:
        stop_all(reversed(children))
    return finish_run(case, obs, t0, duration, wall, case.timing.output_mode, folder), folder
