"""In-process closed loop: plant core + camera + the companion's controller, no I/O.

The same cores the two processes use, stepped in one loop:

* control at ``timing.control_period_s`` (1 ms): gravity direction from the
  attitude, rate from the gyro, thrust and torque from eq. 56, realised by the
  rotor mixer, integrated by the rigid body;
* images every ``sensing.image_period_s`` (33 ms), zero-order hold: the features
  and their Jacobian are recomputed only when a frame is taken. A frame whose
  landmarks are not all in view is dropped (counted) and the last features held;
* in the ``level`` mode (:mod:`companion.level`) the points are first turned
  into the gravity-aligned virtual camera (attitude at exposure) and the
  feature errors get the filtered feature-rate damping.

Deterministic for a given case (seeded noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from companion.controller import virtual_spring_control
from companion.jacobian import body_jacobian
from companion.level import FeatureRateFilter, damped_features, level_features, level_jacobian
from companion.moments import DegeneratePointSet, Moments, features_from_moments, interaction_from_moments
from companion.rotations import gravity_direction
from sitl_plant.case import Case
from sitl_plant.mixer import Mixer, RotorLimits
from sitl_plant.rigid_body import RigidBodyState, step

__all__ = ["Trajectory", "simulate"]


@dataclass(frozen=True)
class Trajectory:
    """Recorded run. Rows are samples at ``time_s``; frames are in the world z-up frame.

    position_m (N, 3), quat (N, 4) body FLU -> world, features (N, 4) (held
    values), thrust_n (N,), torque_nm (N, 3, FLU, as realised), saturated (N,)
    bool; image_time_s (M,) and image_points (M, n, 2) normalized points of the
    frames used; s_star (4,); goal position (3,) and yaw; frames_taken,
    frames_dropped; diverged (the run was stopped: non-finite state, below
    ground or beyond 1 km).
    """

    time_s: np.ndarray
    position_m: np.ndarray
    quat: np.ndarray
    features: np.ndarray
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    saturated: np.ndarray
    image_time_s: np.ndarray
    image_points: np.ndarray
    s_star: np.ndarray
    goal_position_m: np.ndarray
    goal_yaw_rad: float
    control_steps: int
    frames_taken: int
    frames_dropped: int
    diverged: bool

    @property
    def euler_rad(self) -> np.ndarray:
        """(N, 3) roll, pitch, yaw (rad) of the z-y-x convention (FLU body, z-up world)."""
        w, x, y, z = self.quat.T
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.column_stack([roll, pitch, yaw])

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.euler_rad[:, 2]

    @property
    def tilt_rad(self) -> np.ndarray:
        """(N,) angle between body z and world up (rad)."""
        x, y = self.quat[:, 1], self.quat[:, 2]
        return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))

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

    rec = {k: [] for k in ("t", "p", "q", "s", "thrust", "torque", "sat")}
    img_t, img_pts = [], []
    features = jacobian = None
    level = case.level.enabled
    rates = FeatureRateFilter(case.level.rate_alpha, case.level.rate_beta)
    taken = dropped = done = 0
    diverged = False
    for k in range(steps):
        t = k * dt
        if k % image_every == 0:
            taken += 1
            pixels = case.camera.observe(landmarks, state.position_m, state.quat, case.sensing.noise_px, rng)
            if np.all(case.camera.in_view(pixels)):
                pts = case.camera.to_normalized(pixels)
                try:
                    if level:
                        measured, jacobian = level_features(pts, gravity_direction(state.quat), desired.z_star_m, desired.a_star, offset)
                        features = damped_features(measured, rates.update(measured, t), case.level)
                    else:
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

        y = gravity_direction(state.quat)
        P = level_jacobian(jacobian, y) if level else jacobian
        out = virtual_spring_control(features, P, desired.s_star, y, state.omega_rad_s, case.controller)
        thrust, torque, saturated = mixer.realise(out.thrust_n, out.torque_nm)
        if k % case.timing.record_every == 0:
            rec["t"].append(t)
            rec["p"].append(state.position_m)
            rec["q"].append(state.quat)
            rec["s"].append(features)
            rec["thrust"].append(thrust)
            rec["torque"].append(torque)
            rec["sat"].append(saturated)
        for _ in range(substeps):
            state = step(state, case.vehicle, thrust, torque, h)
        done += 1
        if not np.all(np.isfinite(state.position_m)) or state.position_m[2] < -1.0 or abs(state.position_m).max() > 1e3:
            diverged = True
            break
        if progress is not None and k % 1000 == 0:
            progress(t)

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
        diverged=diverged,
    )
