"""The simulated vehicle as a flight controller sees it: physics, sensors, camera, FC logic.

No I/O and no clocks: :meth:`Plant.advance` moves sim time by one step. The
process shell (:mod:`sitl_plant.server`) does the MAVLink, Zenoh and pacing.

Start: without a case the vehicle stands disarmed on the ground below Point A.
With a case it is *held* at the case's start pose (a hand launch: no physics,
rates zero) until it is armed in OFFBOARD; then it is released. Sim time runs
from 0 in both cases.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ibvs_common.image_wire import Frame
from ibvs_common.frames import floats, gravity_direction
from sitl_plant.attitude_error import AttitudeError
from sitl_plant.config import PlantConfig
from sitl_plant.exposure import AutoExposure
from sitl_plant.flight_controller import DESCENDING_MODES, FlightController, Mode
from sitl_plant.ground import ground_contact
from sitl_plant.imu import Imu
from sitl_plant.mixer import Mixer, RotorLimits
from sitl_plant.render import Renderer
from sitl_plant.rigid_body import RigidBodyState, specific_force_floats, step_floats
from sitl_plant.wind import Wind

__all__ = ["Plant"]

_LAND_DETECT_S = 0.3
_SPUN_UP_SHARE = 0.1
"""An external flight controller's rotors carrying this share of the weight have been armed and
spun up: a vehicle held at its start pose is let go."""


class Plant:
    """One vehicle; ``k`` is the step index, ``time_s = k * step_s``."""

    def __init__(self, config: PlantConfig):
        self.config = config
        self.step_s = config.clock.step_s
        self._fc_clock_moved = bool(config.clock.fc_offset_s or config.clock.fc_drift_ppm)
        self.k = 0
        self.fc = FlightController(params=config.flight_controller)
        r = config.rotors
        self.mixer = Mixer(r.arm_m, r.torque_ratio_m, RotorLimits(r.min_thrust_n, r.max_thrust_n))
        self.imu = Imu(config.imu, seed=config.seed)
        render = config.render
        if config.sensing.noise_px > 0:  # a case's point noise, drawn into the frames
            render = dataclasses.replace(render, point_noise_px=config.sensing.noise_px)
        self._render_settings = render
        self._renderer: Renderer | None = None  # built on the first frame: the in-process loop never renders
        self.auto_exposure = AutoExposure(render.auto_exposure_speed) if render.auto_exposure else None
        gear = config.ground.gear_height_m
        if config.start is None:
            self.state = RigidBodyState.at_rest((0.0, 0.0, gear))
            self.held = False
        else:
            self.state = RigidBodyState.at_rest(config.start.position_m, config.start.quat)
            self.held = True
        self.on_ground = bool(self.state.position_m[2] <= gear)
        self._ground_since_s = 0.0 if self.on_ground else None
        self.touchdown_speeds_m_s: list[float] = []
        self.saturated_steps = 0
        self.frame_seq = 0
        self.camera_stalled_until_s = -1.0
        self.release_time_us: int | None = None
        self.last_thrust_n = 0.0  # realised by the rotors in the last step (N, +z body)
        self.last_torque_nm = (0.0, 0.0, 0.0)  # realised (N m, FLU; 3 floats)
        self.commanded_thrust_n = 0.0  # what the flight controller asked of the mixer in the last step
        self.commanded_torque_nm = (0.0, 0.0, 0.0)
        self.last_saturated = False
        self._image_every = max(1, int(round(config.sensing.image_period_s / self.step_s)))
        self._frames_from_k = 0  # the step the camera's frame clock counts from
        self._frames_from_seq = 0  # the frame its noise counts from
        sensing = config.sensing
        self.attitude_error = AttitudeError(sensing.attitude_bias_deg, sensing.attitude_noise_deg,
                                            sensing.attitude_noise_time_s, self.step_s, config.seed)
        self.wind = Wind(config.wind, self.step_s, config.seed)
        self.imu_sample = self.imu.sample(self.state.omega_rad_s, self._rest_specific_force())

    @property
    def state(self) -> RigidBodyState:
        """The vehicle's true state (frames of :class:`RigidBodyState`), made from
        :attr:`state_floats` when first asked for in a step."""
        if self._state is None:
            self._state = RigidBodyState.from_floats(self._floats)
        return self._state

    @state.setter
    def state(self, value: RigidBodyState) -> None:
        self._state, self._floats = value, value.floats()

    @property
    def state_floats(self) -> tuple[float, ...]:
        """The true state as 13 plain floats (:meth:`RigidBodyState.floats`), which the step runs on."""
        return self._floats

    @property
    def reported_quat(self) -> np.ndarray:
        """The attitude the flight controller reports (FLU -> ENU): the truth turned by the
        ``[sensing]`` attitude bias and noise."""
        quat = self._state.quat if self._state is not None else np.array(self._floats[6:10])
        return self.attitude_error.reported(quat)

    @property
    def release_step(self) -> int | None:
        """The step at which the vehicle was released (None: not yet)."""
        return None if self.release_time_us is None else int(round(self.release_time_us * 1e-6 / self.step_s))

    @property
    def time_s(self) -> float:
        return self.k * self.step_s

    @property
    def time_us(self) -> int:
        return int(round(self.k * self.step_s * 1e6))

    @property
    def time_ms(self) -> int:
        return int(round(self.k * self.step_s * 1e3))

    @property
    def fc_time_us(self) -> int:
        """The flight controller's clock now (us): ``[clock] fc_offset_s`` and ``fc_drift_ppm``
        applied to sim time (sim time itself when both are 0)."""
        if not self._fc_clock_moved:
            return self.time_us
        c = self.config.clock
        return int(round(c.fc_offset_s * 1e6 + self.k * self.step_s * 1e6 * (1 + c.fc_drift_ppm * 1e-6)))

    @property
    def fc_time_ms(self) -> int:
        """The flight controller's clock now (ms, ``time_boot_ms``)."""
        return self.time_ms if not self._fc_clock_moved else self.fc_time_us // 1000

    def step_of_fc_us(self, fc_us: float) -> float:
        """The (fractional) step at which the flight controller's clock read ``fc_us`` (us)."""
        if not self._fc_clock_moved:
            return fc_us / (self.step_s * 1e6)
        c = self.config.clock
        return (fc_us - c.fc_offset_s * 1e6) / (1 + c.fc_drift_ppm * 1e-6) / (self.step_s * 1e6)

    def step_of_fc_ms(self, fc_ms: int) -> float:
        """The step whose ``time_boot_ms`` was ``fc_ms``: the first whose clock reached it (a
        millisecond stamp is its step's clock rounded down)."""
        if not self._fc_clock_moved:
            return fc_ms / (self.step_s * 1e3)
        return math.ceil(self.step_of_fc_us(fc_ms * 1e3) - 1e-6)

    def _rest_specific_force(self) -> np.ndarray:
        return -self.config.vehicle.gravity_m_s2 * gravity_direction(self.state.quat)

    @property
    def renderer(self) -> Renderer:
        """The camera's renderer (its ground texture takes ~0.1 s to make, so only when first needed)."""
        if self._renderer is None:
            self._renderer = Renderer(self.config.camera, self.config.landmarks, self._render_settings, self.config.clutter)
        return self._renderer

    def frame_due(self) -> bool:
        """A frame is taken every image period, except during an injected camera stall; counted
        from the start, or under an external flight controller from the release."""
        return (self.k - self._frames_from_k) % self._image_every == 0 and self.time_s >= self.camera_stalled_until_s

    def stall_camera(self, seconds: float) -> None:
        """Fault injection: publish no frames for the next ``seconds`` of sim time."""
        self.camera_stalled_until_s = self.time_s + seconds
        self.fc.events.append(f"fault: camera stalled for {seconds:g} s")

    def render(self) -> Frame:
        """The camera frame of the current step (the next in sequence); its noise is drawn from
        (seed, seq) alone (the key (seed, seq, 0), which every recorded run used), so a run's frames
        do not depend on how fast its peers are. Under an external flight controller the sequence
        and the lighting's clock count from the release, as the frame clock does."""
        seq = self.frame_seq
        key = (self.config.seed, seq - self._frames_from_seq, 0)
        rng = np.random.default_rng(key) if self.renderer.settings.noisy else None
        s, exposure = self.state, self.auto_exposure
        img = self.renderer.render(s.position_m, s.quat, rng, s.velocity_m_s, s.omega_rad_s,
                                   self.time_s - self._frames_from_k * self.step_s, exposure.gain if exposure is not None else 1.0)
        self.frame_seq += 1
        if exposure is not None:
            exposure.meter(img)
        return Frame(img, stamp_ns=self.fc_time_us * 1000, seq=seq)

    def setpoints_matter(self) -> bool:
        """Whether an offboard setpoint can move the vehicle now or later in this flight: not while
        the flight controller descends by itself (AUTO_LAND, AUTO_RTL) nor once it has disarmed
        after a flight."""
        if self.fc.mode in DESCENDING_MODES:
            return False
        return self.fc.armed or self.release_time_us is None

    def landed(self) -> bool:
        return self.on_ground or self.held

    def advance(self) -> None:
        """Run the FC on this step's IMU sample, integrate one step, sample the IMU again."""
        s = self._floats
        thrust, torque = self.fc.update(self.time_s, s[6:10], self.imu_sample.gyro_rad_s, s[3:6], self.step_s)
        self.commanded_thrust_n, self.commanded_torque_nm = thrust, torque
        if self.held and self.fc.armed and self.fc.mode == Mode.OFFBOARD:
            self._release()
        self._integrate(thrust, torque)

    def advance_external(self, thrust_n: float, torque_nm: np.ndarray) -> None:
        """One step under a wrench an external flight controller's rotors made (N, N m FLU; the
        rotors' limits already applied), e.g. ArduPilot's over its JSON interface; a held vehicle
        is released first if the rotors carry enough (:meth:`release_if_spun_up`)."""
        self.commanded_thrust_n, self.commanded_torque_nm = thrust_n, np.asarray(torque_nm, dtype=float)
        self.release_if_spun_up(thrust_n)
        self._integrate(thrust_n, self.commanded_torque_nm, through_mixer=False)

    def release_if_spun_up(self, thrust_n: float) -> None:
        """Under an external flight controller, a held vehicle is released once the rotors carry a
        tenth of its weight (N; it has been armed and spun up; eq. 56 may ask for less than the
        weight at the start, as Case 1's descent from 5.5 m does). The camera's frame clock starts
        again at this step, so a frame of the still vehicle is due now: a real flight stack's boot
        and arming take a different number of steps in each run, and the frames must keep their
        phase to the release, not to the start, for two runs to see the same flight (so do the
        frames' noise, lighting and auto exposure: :meth:`render`)."""
        if self.held and thrust_n >= _SPUN_UP_SHARE * self.config.vehicle.mass_kg * self.config.vehicle.gravity_m_s2:
            self.fc.armed = True  # the external flight controller's, as far as the truth record can tell
            self._release()
            self._frames_from_k, self._frames_from_seq = self.k, self.frame_seq
            if self.auto_exposure is not None:  # metering starts again too: its target is the release frame's mean
                self.auto_exposure = AutoExposure(self.auto_exposure.speed)

    def _release(self) -> None:
        self.held = False
        self.release_time_us = self.time_us
        self.fc.events.append(f"released from hold at t={self.time_s:.3f} s")

    def _integrate(self, thrust: float, torque: np.ndarray, through_mixer: bool = True) -> None:
        dt = self.step_s
        if self.held:
            self.k += 1
            self.imu_sample = self.imu.sample((0.0, 0.0, 0.0), self._rest_specific_force())
            return
        saturated = False
        if through_mixer:
            thrust, torque, saturated = self.mixer.realise(thrust, torque)
        self.saturated_steps += saturated
        self.last_saturated = bool(saturated)
        self.last_thrust_n, self.last_torque_nm = thrust, torque
        before = self._floats
        after = step_floats(before, self.config.vehicle, thrust, floats(torque), dt, self.wind.advance())
        gear = self.config.ground.gear_height_m
        state = None
        if not after[2] > gear:  # on or below the gear height (or NaN): the ground takes over
            state, contact = ground_contact(RigidBodyState.from_floats(after), gear, self.on_ground)
            after = state.floats()
            if contact.touchdown_speed_m_s is not None:
                self.touchdown_speeds_m_s.append(contact.touchdown_speed_m_s)
                self.fc.events.append(f"touchdown at {contact.touchdown_speed_m_s:.2f} m/s")
        self.on_ground = state is not None
        self.k += 1
        self.attitude_error.advance()
        if self.on_ground:
            self._ground_since_s = self.time_s if self._ground_since_s is None else self._ground_since_s
            if self.fc.armed and self.fc.mode in DESCENDING_MODES and self.time_s - self._ground_since_s >= _LAND_DETECT_S:
                self.fc.disarm("landed, disarmed")
        else:
            self._ground_since_s = None
        self._floats, self._state = after, state
        self.imu_sample = self.imu.sample(after[10:13], specific_force_floats(before, after, self.config.vehicle.gravity_m_s2, dt))
