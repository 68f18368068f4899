"""In-process closed loop: the plant's core and the daemon's own FCU shell, stepped together, no I/O.

The same objects the two processes run, in one loop at the case's physics period (1 ms):

* the plant (:class:`sitl_plant.plant.Plant`): rigid body, mixer, IMU, ground, and its emulated
  flight controller with the offboard rules and the rate loop; it holds the vehicle at the case's
  start until it is armed in OFFBOARD;
* the daemon's :class:`~companion.fcu_shell.FcuShell` with the config the orchestrator would give
  the daemon (:func:`~ibvs_sitl.run_configs.companion_config_for`, lockstep): its event handling
  (start-up: streams, OFFBOARD, arm, each confirmed by a heartbeat; failsafes; a repeated sample
  answered with the same setpoint; the lockstep frame wait) and its periodic duties (the FCU
  timeout, TIMESYNC), every 10 ms of sim time as the daemon's loop does them;
* between them an :class:`~ibvs_sitl.plant_link.PlantLink`: the plant's stream table, command
  handling and setpoint decoding, as its MAVLink server has them, without the bytes.

What differs from the two-process run: frames are the landmark projections with Gaussian point
noise (``sensing.noise_px``, seeded) put straight into the shell's feature store, instead of
rendered images and blob detection; values keep float64; the attitude is the plant's reported one.
A frame with a landmark out of view is rejected, as the daemon would. Time 0 of the
:class:`~ibvs_sitl.trajectory.Trajectory` is the release from the hold. Deterministic for a given
case.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from companion.config import CompanionConfig
from companion.feature_store import FeatureStore
from companion.fcu_shell import FcuShell
from companion.vision import PointMeasurement, Rejected
from ibvs_common.logs import OnceLog
from ibvs_sitl.case import Case, with_output
from ibvs_sitl.plant_link import PlantLink
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.trajectory import Trajectory
from sitl_plant.config import PlantConfig
from sitl_plant.plant import Plant

__all__ = ["InProcessRun", "simulate", "PAPER_CONDITIONS"]

PAPER_CONDITIONS = ("torque setpoints at the physics rate (1 kHz), the landmarks' ideal projections with no field-of-view "
                    "limit (so never lost), the case's own image noise only, rotors unlimited as the cases have them")
"""What ``paper_conditions`` means: the paper's own simulation, as far as it says."""

log = logging.getLogger("ibvs_sitl.closed_loop")
log.setLevel(logging.ERROR)  # the simulated camera's counted problems (a landmark out of view) are in the
#                              trajectory (frames_dropped): a batch or a sweep of hundreds of runs prints none
_RELEASE_TIMEOUT_S = 10.0
_TICK_EVERY_S = 0.01
"""The shell's periodic duties run this often (sim time), as the daemon's loop wakes at least every 10 ms."""


class InProcessRun:
    """One in-process flight: :meth:`advance` steps the plant and the companion one physics step."""

    def __init__(self, case: Case, companion: CompanionConfig | None = None, field_of_view: bool = True,
                 plant: PlantConfig | None = None):
        """``companion``, ``plant``: their configs instead of the case's; ``field_of_view = False``:
        the paper's projections, never out of view (a point behind the camera still is)."""
        self.case = case
        self.field_of_view = field_of_view
        self.plant = Plant(plant or plant_config_for(case))
        config = companion or companion_config_for(case)
        self.store = FeatureStore(OnceLog(log))
        self.features: list[tuple[int, np.ndarray]] = []  # (time us, points) of each frame the step used
        self.shell = FcuShell(config, self.store, self.store.once, self._on_features)
        self.link = PlantLink(self.plant, config.mavlink.stream_interval_us, config.clock.control_rate_hz)
        self._rng = np.random.default_rng(case.info.seed)
        self._tick_every = max(1, round(_TICK_EVERY_S / self.plant.step_s))
        self.frames_taken = self.frames_dropped = 0

    def _on_features(self, message: dict) -> None:
        self.features.append((self.plant.time_us, message["points"]))

    def _frame(self) -> None:
        """The camera's frame of this step: its points into the feature store, then announced."""
        p, case = self.plant, self.case
        stamp_ns = p.time_us * 1000
        pixels = case.camera.observe(case.landmarks.array, p.state.position_m, p.state.quat, case.sensing.noise_px, self._rng)
        self.frames_taken += 1
        seen = case.camera.in_view(pixels) if self.field_of_view else np.isfinite(pixels).all(axis=1)
        if np.all(seen):
            self.store.put(PointMeasurement(case.camera.to_normalized(pixels), stamp_ns))
        else:
            self.frames_dropped += 1
            self.store.put(Rejected("missing landmark: out of view", stamp_ns))
        self.link.announce_frame(p.time_us)

    def advance(self) -> None:
        """One physics step: the frame and telemetry due, the companion's answers, the plant."""
        p, shell, link = self.plant, self.shell, self.link
        if p.frame_due():
            self._frame()
        link.publish_step()
        events = link.receive(0.0)
        if events:
            now_s = p.time_s
            for event in events:
                shell.handle(link, event, now_s)
        if p.k % self._tick_every == 0:
            shell.tick(link, p.time_s)
        p.advance()


def simulate(case: Case, progress: Callable[[float], None] | None = None, output_mode: str | None = None,
             camera_stall: tuple[float, float] | None = None, companion: CompanionConfig | None = None,
             paper_conditions: bool = False, plant: PlantConfig | None = None) -> Trajectory:
    """Run ``case`` for its duration after the release; ``progress(sim_time_s)`` about once per sim second.

    ``output_mode``: ``rates`` or ``torque`` instead of the case's; ``camera_stall = (start,
    length)`` (s, the start after the release): no frames for that long, as the plant's
    ``SIM_CAM_STALL_S`` does; ``companion``, ``plant``: their configs instead of the case's (e.g.
    another flight controller's rate loop);
    ``paper_conditions``: the paper's simulation (:data:`PAPER_CONDITIONS`)."""
    if paper_conditions:
        output_mode = "torque"
    run = InProcessRun(case if output_mode is None else with_output(case, output_mode), companion,
                       field_of_view=not paper_conditions, plant=plant)
    case, plant, shell = run.case, run.plant, run.shell
    stall_start_us = None if camera_stall is None else int(round(camera_stall[0] * 1e6))
    rec = {k: [] for k in ("t", "p", "q", "s", "thrust", "torque", "sat")}
    done = 0
    diverged = False
    t0_us: int | None = None
    end_us = None
    frames_before = (0, 0)
    features_before = 0
    step_us, record_every = int(round(plant.step_s * 1e6)), case.timing.record_every
    now_us = plant.time_us
    while end_us is None or now_us < end_us:
        if stall_start_us is not None and t0_us is not None and now_us - t0_us >= stall_start_us:
            plant.stall_camera(camera_stall[1])
            stall_start_us = None
        saturated_before = plant.saturated_steps
        run.advance()
        now_us = plant.time_us
        if t0_us is None:
            if plant.release_time_us is None:
                if plant.time_s > _RELEASE_TIMEOUT_S:
                    raise RuntimeError(f"{case.info.name}: not released (armed in OFFBOARD) within {_RELEASE_TIMEOUT_S:g} s; "
                                       f"companion state {shell.step.state.value}")
                continue
            t0_us = plant.release_time_us
            end_us = t0_us + int(round(case.info.duration_s * 1e6))
            frames_before, features_before = (run.frames_taken, run.frames_dropped), len(run.features)
        k = (now_us - t0_us) // step_us
        if k % record_every == 0:
            view_s = shell.step.view_s
            rec["t"].append((now_us - t0_us) * 1e-6)
            rec["p"].append(plant.state.position_m)
            rec["q"].append(plant.state.quat)
            rec["s"].append(shell.step.s_star if view_s is None else view_s)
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
    used = run.features[features_before:]
    return Trajectory(
        time_s=np.array(rec["t"]),
        position_m=np.array(rec["p"]),
        quat=np.array(rec["q"]),
        features=np.array(rec["s"]),
        thrust_n=np.array(rec["thrust"]),
        torque_nm=np.array(rec["torque"]),
        saturated=np.array(rec["sat"], dtype=bool),
        image_time_s=np.array([(t - t0_us) * 1e-6 for t, _ in used]) if t0_us is not None else np.array([]),
        image_points=np.array([points for _, points in used]),
        s_star=desired.s_star,
        goal_position_m=np.array(case.goal.position_m),
        goal_yaw_rad=case.goal.yaw_rad,
        control_steps=done,
        frames_taken=run.frames_taken - frames_before[0],
        frames_dropped=run.frames_dropped - frames_before[1],
        diverged=diverged or not plant.fc.armed,
        events=tuple(plant.fc.events),
    )
