"""In-process closed loop: plant core + camera + the companion's controller, no I/O.

The same cores the two processes use, stepped in one loop:

* control at ``timing.control_period_s`` (1 ms): gravity direction from the
  attitude, rate from the gyro, thrust and torque from eq. 56, realised by the
  rotor mixer, integrated by the rigid body;
* images every ``sensing.image_period_s`` (33 ms), zero-order hold: the features
  and their Jacobian are recomputed only when a frame is taken. A frame whose
  landmarks are not all in view is dropped (counted) and the last features held.

Deterministic for a given case (seeded noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from companion.controller import virtual_spring_control
from companion.jacobian import body_jacobian
from companion.moments import DegeneratePointSet, Moments, features_from_moments, interaction_from_moments
from companion.rotations import gravity_direction, tilt_of, yaw_of
from sitl_plant.case import Case
from sitl_plant.mixer import Mixer, RotorLimits
from sitl_plant.rigid_body import RigidBodyState, step

__all__ = ["Trajectory", "simulate"]


@dataclass(frozen=True)
class Trajectory:
    """Recorded run. Rows are samples at ``time_s``; frames are in the world z-up frame.

    position_m (N, 3), yaw_rad (N,), tilt_rad (N,), features (N, 4) (held
    values), thrust_n (N,), torque_nm (N, 3, FLU, as realised), saturated (N,)
    bool; image_time_s (M,) and image_points (M, n, 2) normalized points of the
    frames used; s_star (4,); goal position (3,) and yaw; frames_dropped.
    """

    time_s: np.ndarray
    position_m: np.ndarray
    yaw_rad: np.ndarray
    tilt_rad: np.ndarray
    features: np.ndarray
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    saturated: np.ndarray
    image_time_s: np.ndarray
    image_points: np.ndarray
    s_star: np.ndarray
    goal_position_m: np.ndarray
    goal_yaw_rad: float
    frames_dropped: int
    diverged: bool

    @property
    def position_error_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_m - self.goal_position_m, axis=1)

    @property
    def yaw_error_rad(self) -> np.ndarray:
        return (self.yaw_rad - self.goal_yaw_rad + math.pi) % (2 * math.pi) - math.pi

    @property
    def feature_error(self) -> np.ndarray:
        err = self.features - self.s_star
        err[:, 3] = (err[:, 3] + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        return err


def simulate(case: Case, progress: Callable[[float], None] | None = None) -> Trajectory:
    """Run ``case`` for its duration; ``progress(sim_time_s)`` is called about once per sim second."""
    dt = case.timing.control_period_s
    substeps = case.timing.physics_substeps
    h = dt / substeps
    steps = int(round(case.info.duration_s / dt))
    image_every = max(1, int(round(case.sensing.image_period_s / dt)))
    rng = np.random.default_rng(case.info.seed)
    mixer = Mixer(case.rotors.arm_m, case.rotors.torque_ratio_m, RotorLimits(case.rotors.min_thrust_n, case.rotors.max_thrust_n))
    landmarks = case.landmarks.array
    desired = case.desired_features()
    offset = np.asarray(case.camera.offset_flu_m)
    state = RigidBodyState.at_rest(case.start.position_m, case.start.quat)

    rec = {k: [] for k in ("t", "p", "yaw", "tilt", "s", "thrust", "torque", "sat")}
    img_t, img_pts = [], []
    features = jacobian = None
    dropped = 0
    diverged = False
    for k in range(steps):
        t = k * dt
        if k % image_every == 0:
            pixels = case.camera.observe(landmarks, state.position_m, state.quat, case.sensing.noise_px, rng)
            if np.all(case.camera.in_view(pixels)):
                pts = case.camera.to_normalized(pixels)
                try:
                    m = Moments.from_points(pts)
                    features = features_from_moments(m, desired.z_star_m, desired.a_star)
                    jacobian = body_jacobian(interaction_from_moments(m, desired.z_star_m, desired.a_star), offset)
                    img_t.append(t)
                    img_pts.append(pts)
                except DegeneratePointSet:
                    dropped += 1
            else:
                dropped += 1
        if features is None:
            raise RuntimeError(f"{case.info.name}: landmarks not all in view at the start pose")

        out = virtual_spring_control(
            features, jacobian, desired.s_star, gravity_direction(state.quat), state.omega_rad_s, case.controller
        )
        thrust, torque, saturated = mixer.realise(out.thrust_n, out.torque_nm)
        if k % case.timing.record_every == 0:
            rec["t"].append(t)
            rec["p"].append(state.position_m)
            rec["yaw"].append(yaw_of(state.quat))
            rec["tilt"].append(tilt_of(state.quat))
            rec["s"].append(features)
            rec["thrust"].append(thrust)
            rec["torque"].append(torque)
            rec["sat"].append(saturated)
        for _ in range(substeps):
            state = step(state, case.vehicle, thrust, torque, h)
        if not np.all(np.isfinite(state.position_m)) or state.position_m[2] < -1.0 or abs(state.position_m).max() > 1e3:
            diverged = True
            break
        if progress is not None and k % 1000 == 0:
            progress(t)

    return Trajectory(
        time_s=np.array(rec["t"]),
        position_m=np.array(rec["p"]),
        yaw_rad=np.array(rec["yaw"]),
        tilt_rad=np.array(rec["tilt"]),
        features=np.array(rec["s"]),
        thrust_n=np.array(rec["thrust"]),
        torque_nm=np.array(rec["torque"]),
        saturated=np.array(rec["sat"], dtype=bool),
        image_time_s=np.array(img_t),
        image_points=np.array(img_pts),
        s_star=desired.s_star,
        goal_position_m=np.array(case.goal.position_m),
        goal_yaw_rad=case.goal.yaw_rad,
        frames_dropped=dropped,
        diverged=diverged,
    )
