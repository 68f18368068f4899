"""The companion's link to the flight controller: a small interface, and its pymavlink implementation.

The daemon talks to the flight controller only through :class:`FcuLink`
(the shape of httpx's transport: send, receive, close), so everything above
it is tested without MAVLink. :class:`MavlinkFcuLink` is the one
implementation that speaks MAVLink 2, and the one place where MAVLink's FRD
and NED meet the companion's FLU and ENU (through :mod:`ibvs_common.frames`):

* in: HEARTBEAT -> :class:`Heartbeat` (the flight stack, and whether its mode is the offboard
  mode and it is armed); ATTITUDE_QUATERNION (FRD -> NED) ->
  :class:`Attitude` (FLU -> ENU); HIGHRES_IMU (FRD) -> :class:`ImuSample`
  (FLU); CAMERA_TRIGGER -> :class:`FrameAnnounced`; COMMAND_ACK of our
  requests -> :class:`CommandAck`; garbage, bad signatures, non-unit or
  non-finite attitudes, IMU values beyond any sensor's range ->
  :class:`BadInput`. Only messages from the target system and component count.
* out: :class:`~companion.setpoints.RateCommand` -> SET_ATTITUDE_TARGET
  (type mask 128: body rates FRD + thrust, or 0 with the measured attitude
  under ``rates_with_attitude``; ``time_boot_ms`` = the IMU sample's time, mod 2^32
  ms so it wraps after 49.7 days instead of failing), :class:`~companion.setpoints.TorqueCommand` ->
  SET_ACTUATOR_CONTROL_TARGET group 0; the requests ``offboard`` (DO_SET_MODE
  of the flight stack's offboard mode: PX4 OFFBOARD, ArduPilot GUIDED_NOGPS),
  ``arm``, ``land``, ``heartbeat`` (REQUEST_MESSAGE HEARTBEAT: the mode is
  confirmed from it) and ``streams`` (SET_MESSAGE_INTERVAL of HIGHRES_IMU and
  ATTITUDE_QUATERNION, where the stack needs asking); HEARTBEAT as an onboard
  controller (type 18, autopilot 8); STATUSTEXT; TIMESYNC requests stamped with
  the newest IMU stamp, whose answers -> :class:`LoopLatency` (the FC's own
  TIMESYNC requests are answered).

The flight stack is the configured one, or with ``autopilot = "auto"`` the one
the first heartbeat names (PX4 until then); a request is never sent in
another stack's terms.
"""

from __future__ import annotations

import math
import select
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.config import MavlinkConfig
from companion.flight_stack import PX4, STACKS, FlightStack, stack_of_autopilot
from companion.control_step import ImuSample
from ibvs_common.frames import quat_ned_frd_to_enu_flu
from ibvs_common import mavlink_fastpath
from ibvs_common.mavlink_io import NO_COMMAND_TYPE_MASK, Tlog, bad_data_reason, mavutil, one_write_per_link, open_link
from companion.setpoints import RateCommand, TorqueCommand
from companion.supervisor import Request
from ibvs_common.signing import signing_of

__all__ = ["Heartbeat", "Attitude", "FrameAnnounced", "CommandAck", "LoopLatency", "BadInput", "FcuEvent", "FcuLink", "MavlinkFcuLink",
           "REQUEST_OF_COMMAND", "STREAMED_MESSAGES", "command_of", "stream_interval_us"]

mav = mavutil.mavlink
GYRO_RANGE_RAD_S = 35.0
"""An IMU rate beyond +-2000 deg/s (a MEMS gyro's widest range) is no measurement: refused."""
ACCEL_RANGE_M_S2 = 16 * 9.81 * 2
"""+-32 g, twice the widest common accelerometer range."""
_TIMESYNC_PLAUSIBLE_S = 60.0
"""A TIMESYNC answer more than this after its request is not an answer to ours (another clock)."""
_TIMESYNC_PENDING = 16
"""Requests remembered for their answers (one every 0.5 s: 8 s of them)."""
REQUEST_OF_COMMAND = {mav.MAV_CMD_DO_SET_MODE: Request.OFFBOARD, mav.MAV_CMD_COMPONENT_ARM_DISARM: Request.ARM,
                      mav.MAV_CMD_NAV_LAND: Request.LAND}
"""Which of our requests a COMMAND_ACK answers."""
STREAMED_MESSAGES = (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
"""The streams the control step runs on (asked for with SET_MESSAGE_INTERVAL)."""


def command_of(request: Request, stack: FlightStack) -> tuple[int, float, float]:
    """The COMMAND_LONG (command, param1, param2) that makes ``request`` in ``stack``'s terms (the
    other parameters 0); not for :attr:`Request.STREAMS` (:func:`stream_interval_us`)."""
    if request is Request.OFFBOARD:
        return (mav.MAV_CMD_DO_SET_MODE, *stack.set_mode)
    if request is Request.ARM:
        return mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0
    if request is Request.LAND:
        return mav.MAV_CMD_NAV_LAND, 0, 0
    if request is Request.HEARTBEAT:
        return mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT, 0
    raise ValueError(f"{request} is not one COMMAND_LONG")


def stream_interval_us(configured_us: int, stack: FlightStack, control_rate_hz: float) -> int:
    """The SET_MESSAGE_INTERVAL interval (us) of :data:`STREAMED_MESSAGES`: the configured one, or
    (``configured_us < 0``) the control rate's if it is finite, else what the stack needs asked (0: ask nothing)."""
    if configured_us >= 0:
        return configured_us
    return round(1e6 / control_rate_hz) if math.isfinite(control_rate_hz) else stack.stream_interval_us


@dataclass(frozen=True)
class Heartbeat:
    """The flight controller is alive; ``stack`` its flight stack's name, ``offboard`` whether it is
    in that stack's offboard mode, ``armed`` its armed flag (None: not known)."""

    stack: str = "px4"
    offboard: bool | None = None
    armed: bool | None = None


@dataclass(frozen=True)
class Attitude:
    """The FC's attitude estimate (w, x, y, z): body FLU -> world ENU."""

    quat_enu_flu: np.ndarray


@dataclass(frozen=True)
class FrameAnnounced:
    """A camera frame was exposed at ``time_us`` (FC clock); lockstep waits for it."""

    time_us: int


@dataclass(frozen=True)
class CommandAck:
    """The FC's answer to one of our requests (offboard, arm, land); MAV_RESULT code."""

    request: Request
    accepted: bool
    result: int


@dataclass(frozen=True)
class LoopLatency:
    """One loop-latency measurement (s, FC clock): TIMESYNC answered at FC time ``tc1`` for a
    request stamped with our newest IMU stamp ``ts1``, so ``tc1 - ts1`` is an IMU sample's trip to
    us plus our packet's trip back, as a setpoint makes it."""

    latency_s: float


@dataclass(frozen=True)
class ClockSample:
    """One TIMESYNC round trip for the clock estimate (:mod:`companion.clock_sync`): sent at our
    ``ts1_ns``, the FC's ``tc1_ns``, received at our ``t4_ns`` (ours: ``CLOCK_MONOTONIC``)."""

    ts1_ns: int
    tc1_ns: int
    t4_ns: int


@dataclass(frozen=True)
class BadInput:
    """Something unusable arrived; ``reason`` says what (counted and logged once by the daemon)."""

    reason: str


FcuEvent = Heartbeat | Attitude | ImuSample | FrameAnnounced | CommandAck | LoopLatency | ClockSample | BadInput


class FcuLink(Protocol):
    """What the daemon needs of a flight-controller link."""

    def send_setpoint(self, time_us: int, command: RateCommand | TorqueCommand) -> None: ...

    def send_no_setpoint(self, time_us: int) -> None:
        """Lockstep: the IMU sample of ``time_us`` was seen and has no setpoint (nothing commanded)."""

    def send_request(self, request: Request) -> None: ...

    def send_heartbeat(self) -> None: ...

    def send_status(self, text: str) -> None: ...

    def send_timesync(self, fc_time_ns: int) -> None: ...

    def receive(self, timeout_s: float) -> list[FcuEvent]: ...

    def reopen(self) -> None: ...

    def close(self) -> None: ...


class MavlinkFcuLink:
    """:class:`FcuLink` over any pymavlink URL (UDP, TCP, serial), optionally signed."""

    def __init__(self, config: MavlinkConfig, tlog: Tlog | None = None, control_rate_hz: float = math.inf, signing=None):
        """``signing``: the link's :class:`~ibvs_common.signing.Signing` (a main reads the key once),
        else read from ``config``."""
        self.config = config
        self.tlog = tlog
        self.control_rate_hz = control_rate_hz
        self.stack: FlightStack = STACKS.get(config.autopilot, PX4)
        self.stack_known = config.autopilot != "auto"
        self.signing = signing if signing is not None else signing_of(config.signing_key_file, config.signing_state_file,
                                                                      config.signing_unsigned, "companion")
        self._timesync_sent: dict[int, int] = {}  # our ts1 (ns) -> the newest IMU stamp then (ns, FC clock)
        self._answers: list[ClockSample] = []
        self.link = self._open()

    def _open(self):
        link = open_link(self.config.url, self.config.system_id, self.config.component_id, self.signing)
        if self.tlog is not None:
            self.tlog.attach(link)
        return link

    def reopen(self) -> None:
        """Close and open the link again (its host name resolved anew)."""
        fresh = self._open()
        self.link.close()
        self.link = fresh

    # ---- out ----------------------------------------------------------------------------
    def send_setpoint(self, time_us: int, command: RateCommand | TorqueCommand) -> None:
        c = self.config
        if isinstance(command, RateCommand):
            with_attitude = command.attitude_ned_frd is not None
            q = command.attitude_ned_frd.tolist() if with_attitude else [1.0, 0.0, 0.0, 0.0]
            mavlink_fastpath.send(self.link, mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, (time_us // 1000) & 0xFFFFFFFF,
                                  c.target_system, c.target_component, 0 if with_attitude else 128,
                                  q, *command.rates_frd_rad_s, command.thrust_norm)
        else:
            controls = [*command.torque_frd_norm, command.thrust_norm, 0.0, 0.0, 0.0, 0.0]
            mavlink_fastpath.send(self.link, mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, time_us, 0,
                                  c.target_system, c.target_component, controls)

    def send_no_setpoint(self, time_us: int) -> None:
        """A SET_ATTITUDE_TARGET stamped ``time_us`` with every field ignored (type_mask 0b11000111):
        it commands nothing, and a lockstep plant takes it as the step's answer."""
        c = self.config
        mavlink_fastpath.send(self.link, mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, (time_us // 1000) & 0xFFFFFFFF,
                              c.target_system, c.target_component, NO_COMMAND_TYPE_MASK, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)

    def send_request(self, request: Request) -> None:
        c = self.config
        if request is Request.STREAMS:
            interval = stream_interval_us(c.stream_interval_us, self.stack, self.control_rate_hz)
            with one_write_per_link([self.link]):  # one datagram: a lockstep relay sees them all at once
                for message in STREAMED_MESSAGES if interval > 0 else ():
                    self.link.mav.command_long_send(c.target_system, c.target_component, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                    0, message, interval, 0, 0, 0, 0, 0)
            return
        command, p1, p2 = command_of(request, self.stack)
        self.link.mav.command_long_send(c.target_system, c.target_component, command, 0, p1, p2, 0, 0, 0, 0, 0)

    def send_heartbeat(self) -> None:
        self.link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def send_status(self, text: str) -> None:
        self.link.mav.statustext_send(mav.MAV_SEVERITY_INFO, text[:50].encode())

    def send_timesync(self, fc_time_ns: int) -> None:
        """A TIMESYNC request (tc1 = 0) stamped ``ts1`` = our ``CLOCK_MONOTONIC`` (ns), remembered
        with our newest IMU stamp ``fc_time_ns`` (ns, FC clock): its answer gives the loop latency
        (the FC's time then minus that stamp) and a clock sample."""
        ts1 = time.monotonic_ns()
        self._timesync_sent[ts1] = fc_time_ns
        while len(self._timesync_sent) > _TIMESYNC_PENDING:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self.link.mav.timesync_send(0, ts1)

    # ---- in -----------------------------------------------------------------------------
    def receive(self, timeout_s: float) -> list[FcuEvent]:
        """Wait up to ``timeout_s`` for input, then return every event that has arrived."""
        fd = getattr(self.link, "fd", None)
        if fd is not None:
            select.select([fd], [], [], timeout_s)
        else:
            time.sleep(min(timeout_s, 0.001))
        events: list[FcuEvent] = []
        try:
            for msg in mavlink_fastpath.messages(self.link):
                if self.tlog is not None:
                    self.tlog.write(msg)
                try:
                    event = self._event(msg)
                except (TypeError, ValueError, AttributeError) as exc:  # a message we cannot read must not stop us
                    event = BadInput(f"{msg.get_type()} unreadable: {type(exc).__name__}: {exc}")
                if event is not None:
                    events.append(event)
                if self._answers:  # a TIMESYNC answer is a latency and a clock sample
                    events.extend(self._answers)
                    self._answers.clear()
        except (OSError, ValueError) as exc:
            events.append(BadInput(f"link error: {exc}"))
        return events

    def _event(self, msg) -> FcuEvent | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return BadInput(bad_data_reason(str(getattr(msg, "reason", ""))))
        c = self.config
        if msg.get_srcSystem() != c.target_system or msg.get_srcComponent() != c.target_component:
            return None
        if kind == "HEARTBEAT":
            if not self.stack_known:
                detected = stack_of_autopilot(msg.autopilot)
                if detected is not None:
                    self.stack, self.stack_known = detected, True
            return Heartbeat(self.stack.name, self.stack.is_offboard(msg.custom_mode),
                             bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED))
        if kind == "HIGHRES_IMU":  # plain floats: the 1 kHz path (numpy on 3-vectors costs more)
            gx, gy, gz, ax, ay, az = msg.xgyro, msg.ygyro, msg.zgyro, msg.xacc, msg.yacc, msg.zacc
            if max(abs(gx), abs(gy), abs(gz)) > GYRO_RANGE_RAD_S or max(abs(ax), abs(ay), abs(az)) > ACCEL_RANGE_M_S2:
                return BadInput(f"HIGHRES_IMU out of range: beyond +-{GYRO_RANGE_RAD_S:g} rad/s or +-{ACCEL_RANGE_M_S2:g} m/s^2")
            return ImuSample(int(msg.time_usec), np.array([gx, -gy, -gz]), np.array([ax, -ay, -az]))  # FRD -> FLU
        if kind == "ATTITUDE_QUATERNION":
            w, x, y, z = msg.q1, msg.q2, msg.q3, msg.q4
            if not (all(map(math.isfinite, (w, x, y, z))) and abs(w * w + x * x + y * y + z * z - 1.0) < 1e-3):
                return BadInput("non-unit or non-finite attitude quaternion ignored")
            return Attitude(quat_ned_frd_to_enu_flu(np.array([w, x, y, z])))
        if kind == "CAMERA_TRIGGER":
            return FrameAnnounced(int(msg.time_usec))
        if kind == "TIMESYNC":
            if msg.tc1 == 0:  # the FC's own request: answered as MAVROS and MAVSDK answer it
                self.link.mav.timesync_send(time.monotonic_ns(), msg.ts1)
                return None
            imu_ns = self._timesync_sent.pop(msg.ts1, None)
            if imu_ns is None:  # not an answer to a request of ours (or a long-lost one)
                return None
            self._answers.append(ClockSample(int(msg.ts1), int(msg.tc1), time.monotonic_ns()))
            latency_s = (msg.tc1 - imu_ns) * 1e-9
            return LoopLatency(latency_s) if 0.0 <= latency_s < _TIMESYNC_PLAUSIBLE_S else None
        if kind == "COMMAND_ACK" and msg.command in REQUEST_OF_COMMAND:
            return CommandAck(REQUEST_OF_COMMAND[msg.command], msg.result == mav.MAV_RESULT_ACCEPTED, int(msg.result))
        return None

    def close(self) -> None:
        self.link.close()
        if self.signing is not None:
            self.signing.save()
        if self.tlog is not None:
            self.tlog.close()
