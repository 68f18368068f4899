"""The companion's control step: one IMU sample, the attitude and the newest frame's points -> a setpoint.

Pure: no sockets, no clocks, no threads. The daemon (:mod:`companion.daemon`)
calls it once per HIGHRES_IMU sample; the harness's in-process loop calls the
same object once per simulated step, so both fly one control law.

Inputs (frames as named):

* :class:`ImuSample` — the flight controller's time (us), gyro (rad/s, body
  FLU) and specific force (m/s^2, body FLU);
* the attitude quaternion (w, x, y, z; body FLU -> world ENU) or None;
* the newest :class:`~companion.vision.PointMeasurement` (normalized points of
  the real camera and their exposure stamp, ns in the FC's clock), whether the
  newest frame was rejected, and a version number that changes with every new
  measurement.

Per step: detect a flight-controller restart (its clock jumps back), update the
gravity direction ``y`` (body FLU), turn a new frame's points into the features
``s`` (4,) and the body Jacobian ``P`` (4, 6) — once per frame, of the real
camera (``paper`` mode) or the gravity-aligned virtual camera with feature-rate
damping (``level`` mode) — ask the :class:`~companion.supervisor.Supervisor`
what to output, run eq. 56 and map thrust (N) and torque (N m, FLU) to a
MAVLink-shaped command (:mod:`companion.setpoints`).

The feature age is the IMU time minus the frame's exposure stamp
(``clock.frame_stamps = "fcu"``: the camera stamps in the FC's clock, as
``sitl-plant`` does by default; ``"companion"``: on this computer's monotonic clock, placed on
the FC's by the TIMESYNC estimate :attr:`ControlStep.clock`, :mod:`companion.clock_sync`) or
minus the IMU time at which the step first saw the frame (``"receipt"``: a camera on a clock
nobody can relate).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from companion.clock_sync import ClockSync
from companion.config import CompanionConfig
from companion.controller import virtual_spring_control
from ibvs_common.frames import floats, gravity_direction
from companion.gravity import ComplementaryGravity
from companion.jacobian import body_jacobian
from companion.level import (ErrorIntegral, FeatureRateFilter, bounded_error, damped_features, lateral_error_limit_m,
                             level_features, level_height, level_jacobian)
from companion.moments import DegeneratePointSet, Moments, features_from_moments, interaction_from_moments
from companion.setpoints import RateCommand, SetpointMapper, TorqueCommand
from companion.supervisor import Output, Request, State, Supervisor
from companion.vertical_speed import VerticalSpeed, hold_thrust_n
from companion.vision import PointMeasurement

__all__ = ["ImuSample", "FrameFeatures", "StepResult", "ControlStep"]

_DEFAULT_DT_S = 0.001
_CLOCK_RESET_US = 1_000_000
_FUTURE_FRAME_US = 100_000
"""A frame stamped this far ahead of the newest IMU stamp cannot be of this FC's clock."""


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample: FC time (us), gyro (rad/s, body FLU), specific force (m/s^2, body FLU)."""

    time_us: int
    gyro_flu_rad_s: np.ndarray
    accel_flu_m_s2: np.ndarray


@dataclass(frozen=True)
class FrameFeatures:
    """The features a frame gave the controller: stamp (ns), ``s`` (4,), its points (N, 2, normalized)."""

    stamp_ns: int
    s: np.ndarray
    points: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """What one step decided.

    ``output`` what it sends; ``command`` the setpoint to send (None: send nothing);
    ``requests`` what to ask the FC; ``transitions`` the state machine's (from, to, why) since the
    last step; ``new_features`` the features of a frame used for the first time;
    ``problem`` a (key, reason) to count and log once.
    """

    output: Output
    command: RateCommand | TorqueCommand | None = None
    requests: tuple[Request, ...] = ()
    transitions: tuple[tuple[str, str, str], ...] = ()
    new_features: FrameFeatures | None = None
    problem: tuple[str, str] | None = None


@dataclass
class _View:
    """Features and Jacobian of the newest usable frame, and when the step first saw it."""

    s: np.ndarray
    jacobian: np.ndarray
    stamp_us: int
    seen_us: int


@dataclass
class ControlStep:
    """The control step of one companion. The shell feeds it the flight controller's events
    (``on_*``) and IMU samples (:meth:`step`); its state machine and setpoint mapping are its own."""

    config: CompanionConfig
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        c = self.config
        self._supervisor = Supervisor(c.startup, c.failsafe)
        k = c.controller
        self._mapper = SetpointMapper(c.output, spring=(k.k_spring[0], k.k_spring[1]), damping=k.gamma)
        self.s_star = np.array(c.target.s_star, dtype=float)
        self._offset = np.array(c.camera.offset_flu_m, dtype=float)
        self._gravity_filter = ComplementaryGravity(c.gravity.accel_gain_1_s)
        self._rates = FeatureRateFilter(c.level.rate_alpha, c.level.rate_beta)
        self._integral = ErrorIntegral(c.level)
        self._saturated = (False, False)
        g = c.controller
        self._lateral_max_m = lateral_error_limit_m(c.level.max_tilt_rad, g.k_spring, g.mass_kg, g.gravity_m_s2) \
            if c.level.max_tilt_rad > 0 else 0.0
        self._vertical = VerticalSpeed(c.controller.gravity_m_s2)
        self._view: _View | None = None
        self._version_seen = 0
        self._rejected = False
        self._last_imu_us: int | None = None
        self.clock = ClockSync()  # the FC's clock from ours: fed by the shell with TIMESYNC round trips

    @property
    def view_s(self) -> np.ndarray | None:
        """The features (4,) of the newest usable frame, as fed to eq. 56 (None before the first)."""
        return None if self._view is None else self._view.s

    # ---- pieces -------------------------------------------------------------------------
    def _gravity(self, imu: ImuSample, attitude_q_enu_flu: np.ndarray | None, dt_s: float) -> np.ndarray | None:
        if self.config.gravity.source == "complementary":
            return self._gravity_filter.update(imu.gyro_flu_rad_s, imu.accel_flu_m_s2, dt_s)
        return None if attitude_q_enu_flu is None else gravity_direction(attitude_q_enu_flu)

    def _features(self, points: np.ndarray, stamp_ns: int, y: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``s`` and ``P`` of a frame (raises DegeneratePointSet); level mode needs ``y``. Feeds the
        gravity-aligned view's height (its ``a_n``, m) to the hold's vertical-speed estimate."""
        t = self.config.target
        if not self.config.level.enabled:
            if y is not None:
                try:
                    self._vertical.on_height(level_height(points, y, t.z_star_m, t.a_star), stamp_ns * 1e-9)
                except DegeneratePointSet:
                    pass  # the real camera's features below decide whether the frame is usable
            m = Moments.from_points(points)
            return features_from_moments(m, t.z_star_m, t.a_star), body_jacobian(interaction_from_moments(m, t.z_star_m, t.a_star), self._offset)
        if y is None:
            raise DegeneratePointSet("no gravity direction yet for the level view")
        s, P = level_features(points, y, t.z_star_m, t.a_star, self._offset)
        stamp_s = stamp_ns * 1e-9
        self._vertical.on_height(float(s[2]), stamp_s)
        level = self.config.level
        rate = self._rates.update(s, stamp_s)
        error = damped_features(s, rate, level) - self.s_star
        if self._integral.enabled:
            error = error + self._integral.update(s - self.s_star, stamp_s, self._saturated, rate)
        error, self._saturated = bounded_error(error, self._lateral_max_m, level.max_vertical_error_m)
        return self.s_star + error, P

    def _take_frame(self, measurement: PointMeasurement, y: np.ndarray | None, now_us: int) -> tuple[FrameFeatures | None, tuple[str, str] | None]:
        if self.config.clock.frame_stamps == "companion":
            fc_stamp_ns = self.clock.to_fc(measurement.stamp_ns)
            if fc_stamp_ns is None:
                self._rejected = True
                return None, ("no_clock_estimate", "frame on the companion's clock before any TIMESYNC answer: waiting "
                                                   "for the FC's clock (frame_stamps = \"companion\")")
            measurement = replace(measurement, stamp_ns=fc_stamp_ns)
        on_fc_clock = self.config.clock.frame_stamps != "receipt"
        if on_fc_clock and measurement.stamp_ns // 1000 > now_us + _FUTURE_FRAME_US:
            # its age would be negative, so it would count as fresh for good: a clock mix-up or a forgery
            self._rejected = True
            return None, ("frame_from_the_future", f"frame stamped {measurement.stamp_ns // 1000 - now_us} us ahead of "
                                                   "the FC's clock: refused (frame_stamps = \"fcu\" needs frames in its clock)")
        try:
            s, P = self._features(measurement.points, measurement.stamp_ns, y)
        except DegeneratePointSet as exc:
            self._rejected = True
            return None, ("degenerate_points", f"frame gave no features: {exc}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(P))):
            self._rejected = True
            return None, ("non_finite_features", "frame gave non-finite features")
        self._view = _View(s, P, measurement.stamp_ns // 1000, now_us)
        problem = None
        late_us = now_us - measurement.stamp_ns // 1000
        if on_fc_clock and late_us > self.config.failsafe.stale_hold_s * 1e6:
            # used, but never fresh: the state machine waits (or holds) on it, so say why, once
            problem = ("frame_from_the_past", f"frame stamped {late_us // 1000} ms behind the FC's clock on arrival, more "
                                              f"than stale_hold_s = {self.config.failsafe.stale_hold_s:g} s: never fresh, "
                                              "so the companion waits (a camera on another clock, or a slow link?)")
        return FrameFeatures(measurement.stamp_ns, s, measurement.points), problem

    @property
    def fc_time_s(self) -> float | None:
        """The flight controller's clock: the newest IMU stamp (s), None before the first."""
        return None if self._last_imu_us is None else self._last_imu_us * 1e-6

    @property
    def feature_age_s(self) -> float | None:
        """The newest usable frame's age at the newest IMU sample (s, by ``frame_stamps``'s clock;
        None before the first): what the state machine judges freshness by."""
        return None if self._last_imu_us is None else self._age_s(self._last_imu_us)

    def _age_s(self, now_us: int) -> float | None:
        if self._view is None:
            return None
        since = self._view.seen_us if self.config.clock.frame_stamps == "receipt" else self._view.stamp_us
        return (now_us - since) * 1e-6

    # ---- the flight controller's events (times: wall s, monotonic) ------------------------------
    @property
    def state(self) -> State:
        """The start-up and failsafe state (:mod:`companion.supervisor`)."""
        return self._supervisor.state

    @property
    def slow_link(self) -> bool:
        """The newest loop-latency measurement is above ``failsafe.max_loop_latency_s``."""
        return self._supervisor.slow_link

    @property
    def last_heartbeat_wall_s(self) -> float | None:
        return self._supervisor.last_heartbeat_wall_s

    @property
    def saturations(self) -> tuple[int, int]:
        """Setpoints whose thrust, and whose torque, the mapping had to clip."""
        return self._mapper.thrust_saturations, self._mapper.torque_saturations

    def on_fcu_input(self, wall_s: float) -> None:
        """Any valid message from the FCU arrived."""
        self._supervisor.on_fcu_input(wall_s)

    def on_heartbeat(self, wall_s: float, offboard: bool | None, armed: bool | None) -> None:
        """A heartbeat: whether it shows the offboard mode and armed (None: unknown)."""
        self._supervisor.on_fcu_heartbeat(wall_s, offboard, armed, self.fc_time_s)

    def on_ack(self, request: Request, accepted: bool) -> None:
        self._supervisor.on_ack(request, accepted)

    def on_loop_latency(self, latency_s: float) -> bool:
        """A loop-latency measurement (s, FC clock); True if it moved the link across the bound."""
        if self.fc_time_s is None:
            return False
        was_slow = self._supervisor.slow_link
        self._supervisor.on_loop_latency(latency_s, self.fc_time_s)
        return self._supervisor.slow_link != was_slow

    def check_fcu(self, wall_s: float) -> tuple[tuple[str, str, str], ...]:
        """The FCU timeout (wall and FC clocks); the transitions it caused."""
        self._supervisor.check_fcu(wall_s, self.fc_time_s)
        return tuple(self._supervisor.drain_transitions())

    def stop(self) -> tuple[tuple[Request, ...], tuple[tuple[str, str, str], ...]]:
        """The daemon stops: what to ask the FC (LAND if flying) and the transitions."""
        requests = self._supervisor.stop()
        return requests, tuple(self._supervisor.drain_transitions())

    # ---- the step -------------------------------------------------------------------------
    def step(self, imu: ImuSample, attitude_q_enu_flu: np.ndarray | None, latest: PointMeasurement | None,
             frame_rejected: bool, version: int) -> StepResult:
        """Decide and compute this IMU sample's command (see the module docstring)."""
        t_us = int(imu.time_us)
        if self._last_imu_us is not None and t_us < self._last_imu_us - _CLOCK_RESET_US:
            self._view, self._version_seen = None, version
            self._rates.reset()
            self._vertical.reset()
            self._integral.reset()
            self._supervisor.on_fcu_restart()
        if self._last_imu_us is None or t_us < self._last_imu_us:
            dt = _DEFAULT_DT_S
        else:  # a repeated sample (the same stamp) advances nothing
            dt = (t_us - self._last_imu_us) * 1e-6
        self._last_imu_us = t_us
        y = self._gravity(imu, attitude_q_enu_flu, dt)
        if y is not None:
            self._vertical.on_imu(imu.accel_flu_m_s2, y, dt)
        new_features = problem = None
        if version != self._version_seen and latest is not None:
            self._version_seen = version
            self._rejected = False
            new_features, problem = self._take_frame(latest, y, t_us)
        decision = self._supervisor.tick(t_us * 1e-6, self._age_s(t_us), frame_rejected or self._rejected)
        if decision.output is not Output.CONTROL:  # the target is lost (or not yet found): what was integrated is stale
            self._integral.reset()
        command = None
        if decision.output is not Output.NONE:
            command, problem = self._command(decision.output, imu, y, problem, attitude_q_enu_flu)
        return StepResult(decision.output, command, decision.requests, tuple(self._supervisor.drain_transitions()),
                          new_features, problem)

    def _command(self, output: Output, imu: ImuSample, y: np.ndarray | None, problem: tuple[str, str] | None,
                 attitude_q: np.ndarray | None = None) -> tuple[RateCommand | TorqueCommand | None, tuple[str, str] | None]:
        """Eq. 56 on the newest view (``hold``: on ``s*``), mapped to a setpoint; or None and why not."""
        if y is None or self._view is None:
            return None, ("no_attitude", "no attitude or features yet: nothing sent")
        s, P = self._view.s, self._view.jacobian
        if self.config.level.enabled:
            P = level_jacobian(P, y)
        if output is Output.HOLD:
            s = self.s_star
        gyro = tuple(floats(imu.gyro_flu_rad_s))  # plain floats on to eq. 56 and the mapping
        out = virtual_spring_control(s, P, self.s_star, y, gyro, self.config.controller)
        if output is Output.HOLD:  # brake the vertical speed the frames left us with
            out = replace(out, thrust_n=hold_thrust_n(out.thrust_n, self._vertical.up_m_s,
                                                      self.config.failsafe.hold_vertical_damping_1_s,
                                                      self.config.controller.gravity_m_s2))
        if not all(map(math.isfinite, (out.thrust_n, *out.torque_nm.tolist(), *gyro))):
            return None, ("nan_output", "non-finite controller input or output: nothing sent")
        self.counts[f"output_{output.value}"] += 1
        return self._mapper.map(out.thrust_n, out.torque_nm, gyro, attitude_q), problem
