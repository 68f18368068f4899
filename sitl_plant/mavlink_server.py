"""The plant's MAVLink side: the thin server that wires links to the plant's telemetry, commands,
parameters and routing.

System 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2, MAV_TYPE_QUADROTOR, with the modes
and rules of the played flight stack (:mod:`sitl_plant.personality`: PX4 or ArduCopter). What it
sends is built by :mod:`sitl_plant.telemetry`; what a command or a setpoint does is decided by
:mod:`sitl_plant.commands`; the streams of each link by :mod:`sitl_plant.streams`; the parameter
protocol's values by :mod:`sitl_plant.parameters`. None of those touches a socket.

Links: *onboard* links (the companion) stream at ``[telemetry]`` rates, *gcs* links at
``[gcs_telemetry]`` rates; a client's SET_MESSAGE_INTERVAL changes one message on its own link.
CAMERA_TRIGGER (time_usec, seq) goes with every frame published on Zenoh, onboard links only;
STATUSTEXT for every mode change, refusal and failsafe, all links.

Routing, as the MAVLink routing rules say: a message from another system or component is
forwarded, unchanged (signature included), to every other link that has seen its target (system,
and component unless 0); a broadcast (no target, or target system 0) goes to every other link. So
a ground station sees the companion's HEARTBEAT and STATUSTEXT, and a command it sends to
component 191 reaches the companion. Messages for 1/1 are handled, not forwarded.

In: SET_ATTITUDE_TARGET (with every field ignored, ``NO_COMMAND_TYPE_MASK``: a lockstep step
answered with no command, no offboard signal), SET_ACTUATOR_CONTROL_TARGET, COMMAND_LONG (ARM_DISARM 400, DO_SET_MODE
176, NAV_LAND 21, SET_MESSAGE_INTERVAL 511, GET_MESSAGE_INTERVAL 510, REQUEST_MESSAGE 512 of any
streamed message or AUTOPILOT_VERSION, REQUEST_AUTOPILOT_CAPABILITIES 520), SET_MODE,
REQUEST_DATA_STREAM (ArduCopter), PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, TIMESYNC.
A PARAM_SET outside the parameter's bounds is refused with a STATUSTEXT and the kept value echoed.
Anything malformed (non-finite values, bad CRC, bad signature) is counted by reason, logged once
per reason, and ignored.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from ibvs_common import mavlink_fastpath
from ibvs_common.logs import OnceLog, log_event, reason_key
from ibvs_common.mavlink_io import bad_data_reason, mavutil, one_write_per_link, open_link
from ibvs_common.signing import Signing
from sitl_plant import commands
from sitl_plant.flight_controller import CommandResult, UNSUPPORTED
from sitl_plant.parameters import PARAMS, find_param, param_value, set_param
from sitl_plant.personality import personality_of
from sitl_plant.plant import Plant
from sitl_plant.streams import STREAM_NAMES, STREAMS, Streams, name_of_message
from sitl_plant.telemetry import StepTelemetry, autopilot_version

__all__ = ["MavlinkServer", "Link", "PARAMS"]

log = logging.getLogger("sitl_plant.mavlink")
mav = mavutil.mavlink
_SELF = (1, mav.MAV_COMP_ID_AUTOPILOT1)
@dataclass
class Link:
    """One MAVLink connection: its role (``onboard`` or ``gcs``), its streams, and the (system,
    component) pairs seen on it (for routing)."""

    conn: object
    role: str
    streams: Streams
    seen: set = field(default_factory=set)


class MavlinkServer:
    """Owns the links; ``poll`` handles and routes what arrived, ``send_step`` the telemetry of a step."""

    def __init__(self, urls: tuple[str, ...], plant: Plant, signing: Signing | None = None, gcs_urls: tuple[str, ...] = ()):
        if not urls and not gcs_urls:
            raise ValueError("at least one --mavlink URL is needed")
        self.plant = plant
        self.personality = personality_of(plant.config.mavlink.autopilot)
        self.signing = signing
        c = plant.config
        self.links = [Link(open_link(u, *_SELF, signing), "onboard", Streams(c.telemetry, plant.step_s, self.personality)) for u in urls]
        self.links += [Link(open_link(u, *_SELF, signing), "gcs", Streams(c.gcs_telemetry, plant.step_s, self.personality))
                       for u in gcs_urls]
        self.imu_sent = False  # whether the last send_step sent HIGHRES_IMU on an onboard link
        self.rejected = OnceLog(log)
        self.event_listeners: list = []  # called with (sim time us, text) for every STATUSTEXT
        self.answered_step: int | None = None  # newest step whose setpoint (or no-command answer) arrived
        self.answers = 0  # setpoints and no-command answers for a step so far
        self.forwarded = 0
        self.into_step_ns = lambda: 0  # wall time since the current step began (ns; the realtime clock's)

    def close(self) -> None:
        for link in self.links:
            link.conn.close()
        if self.signing is not None:
            self.signing.save()

    def fds(self) -> list[int]:
        return [link.conn.fd for link in self.links if getattr(link.conn, "fd", None) is not None]

    def _telemetry(self) -> StepTelemetry:
        return StepTelemetry(self.plant, self.personality, self.rejected.total())

    # ---- out ----------------------------------------------------------------------
    def _send(self, method: str, *args, role: str | None = None) -> None:
        for link in self.links:
            if role is None or link.role == role:
                mavlink_fastpath.send_named(link.conn, method, args)

    def send_statustexts(self) -> None:
        for text in self.plant.fc.events:
            severity = mav.MAV_SEVERITY_CRITICAL if "failsafe" in text else mav.MAV_SEVERITY_WARNING if "refused" in text else mav.MAV_SEVERITY_INFO
            log.info("statustext: %s", text)
            for listener in self.event_listeners:
                listener(self.plant.time_us, text)
            self._send("statustext_send", severity, text[:50].encode())
        self.plant.fc.events.clear()

    def heartbeat(self) -> None:
        self._send(*self._telemetry().message("HEARTBEAT"))

    def camera_trigger(self, stamp_us: int, seq: int) -> None:
        self._send("camera_trigger_send", stamp_us, seq, role="onboard")

    def one_write_per_link(self):
        """What is sent inside goes out as one write per link (one datagram per step on UDP)."""
        return one_write_per_link([link.conn for link in self.links])

    def send_step(self) -> None:
        """Telemetry due at the plant's current step, on each link at its own rates."""
        k = self.plant.k
        telemetry, built = self._telemetry(), {}
        self.imu_sent = False
        for name, _ in STREAMS:
            for link in self.links:
                every = link.streams.every[name]  # inline: 12 messages x links at every 1 kHz step
                if every and k % every == 0:
                    if name not in built:
                        built[name] = telemetry.message(name)
                    mavlink_fastpath.send_named(link.conn, *built[name])
                    self.imu_sent |= name == "HIGHRES_IMU" and link.role == "onboard"
        self.send_statustexts()

    def resend_imu(self) -> None:
        """The current step's ATTITUDE_QUATERNION and HIGHRES_IMU again, on the onboard links
        that stream them (lockstep: a lost sample or a lost answer must not stall the run)."""
        telemetry = self._telemetry()
        for name in ("ATTITUDE_QUATERNION", "HIGHRES_IMU"):
            message = telemetry.message(name)
            for link in self.links:
                if link.role == "onboard" and link.streams.every["HIGHRES_IMU"]:
                    mavlink_fastpath.send_named(link.conn, *message)

    # ---- in -------------------------------------------------------------------------
    def poll(self) -> int:
        """Handle (and route) every message waiting on every link; returns how many were read."""
        count = 0
        for link in self.links:
            try:
                for msg in mavlink_fastpath.messages(link.conn):
                    count += 1
                    if len(self.links) > 1:
                        self._route(link, msg)
                    self._handle(link, msg)
                    # what handling this message said goes out before the next message is read, so the
                    # order of ACKs and STATUSTEXTs on the wire never depends on how fast a peer answers
                    self.send_statustexts()
            except (OSError, ValueError) as exc:
                self._reject(f"link error: {exc}")
        return count

    def _route(self, came_in: Link, msg) -> None:
        """Forward ``msg`` as the MAVLink routing rules say (module docstring)."""
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if source == _SELF or msg.get_type() == "BAD_DATA":
            return
        came_in.seen.add(source)
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if (target_system, target_component) == _SELF:
            return
        raw = None
        for link in self.links:
            if link is not came_in and (target_system == 0 or any(
                    s == target_system and (target_component == 0 or c == target_component) for s, c in link.seen)):
                raw = raw or msg.get_msgbuf()
                link.conn.write(raw)
                self.forwarded += 1

    def _reject(self, reason: str) -> None:
        self.rejected(reason_key(reason), reason, "rejected_input")

    def _handle(self, link, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._reject(bad_data_reason(str(getattr(msg, "reason", ""))))
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None and self._for_us(msg):
            try:
                handler(link, msg)
            except Exception as exc:  # a message we cannot use must not stop the plant
                self._reject(f"{kind} not handled: {type(exc).__name__}: {exc}")

    @staticmethod
    def _for_us(msg) -> bool:
        """A targeted message counts only for our system (or 0, broadcast) and, where it names one,
        our component (or 0), as PX4's receiver checks them; the rest is only routed."""
        return getattr(msg, "target_system", 0) in (0, _SELF[0]) and getattr(msg, "target_component", 0) in (0, _SELF[1])

    def _on_set_attitude_target(self, link, msg) -> None:
        sp = commands.attitude_target(self.personality, msg.type_mask, msg.q,
                                      (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), msg.thrust)
        self._accept_setpoint(sp, stamp_step=self.plant.step_of_fc_ms(msg.time_boot_ms))

    def _on_set_actuator_control_target(self, link, msg) -> None:
        self._accept_setpoint(commands.actuator_controls(msg.group_mlx, msg.controls),
                              stamp_step=self.plant.step_of_fc_us(msg.time_usec))

    def _accept_setpoint(self, sp, stamp_step: float) -> None:
        if isinstance(sp, str):
            self._reject(sp)
            return
        if sp is not commands.NO_COMMAND:
            self.plant.fc.on_setpoint(sp, self.plant.time_s)
        step = int(round(stamp_step))
        if step > self.plant.k:
            if self.plant.config.clock.mode == "lockstep":  # a stamp from the future must not unlock the clock
                self._reject("lockstep setpoint stamped ahead of the plant's clock (applied, answers no step)")
            return
        self.answers += 1
        if self.answered_step is None or step > self.answered_step:
            self.answered_step = step

    def _on_command_long(self, link, msg) -> None:
        cmd, params = msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if cmd in commands.VEHICLE_COMMANDS:
            result = commands.vehicle_command(self.plant, self.personality, cmd, params)
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = link.streams.set_interval(commands.whole(msg.param1), msg.param2)
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_interval(link, commands.whole(msg.param1))
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(link, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(link, commands.whole(msg.param1))
        else:
            result = CommandResult(UNSUPPORTED, f"command {cmd} unsupported")
        if log.isEnabledFor(logging.DEBUG):
            log_event(log, "command", logging.DEBUG, command=cmd, source=f"{msg.get_srcSystem()}/{msg.get_srcComponent()}",
                      link=link.role, result=result.result, reason=result.reason or "-")
        link.conn.mav.command_ack_send(cmd, result.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _get_interval(self, link: Link, message_id: int) -> CommandResult:
        interval = link.streams.interval_us(message_id)
        if interval is None:
            return CommandResult(mav.MAV_RESULT_DENIED, f"message {message_id} is not streamed")
        link.conn.mav.message_interval_send(message_id, interval)
        return CommandResult(mav.MAV_RESULT_ACCEPTED)

    def _request_message(self, link: Link, message_id: int) -> CommandResult:
        """REQUEST_MESSAGE: AUTOPILOT_VERSION, or any streamed message, once, on ``link``."""
        if message_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            mavlink_fastpath.send_named(link.conn, *autopilot_version())
            return CommandResult(mav.MAV_RESULT_ACCEPTED)
        name = name_of_message(message_id)
        if name not in STREAM_NAMES:
            return CommandResult(mav.MAV_RESULT_DENIED, f"message {message_id} cannot be requested")
        mavlink_fastpath.send_named(link.conn, *self._telemetry().message(name))
        return CommandResult(mav.MAV_RESULT_ACCEPTED)

    def _on_set_mode(self, link, msg) -> None:
        commands.set_mode(self.plant, self.personality, msg.base_mode, *self.personality.set_mode_params(msg.custom_mode))

    def _on_request_data_stream(self, link, msg) -> None:
        link.streams.request_data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))

    def _on_timesync(self, link, msg) -> None:
        """Answer a request with the FC's clock now: the current step's time, plus (realtime) how
        far into the step the wall clock is, as a flight controller's clock runs between its loops."""
        if msg.tc1 == 0:
            link.conn.mav.timesync_send(self.plant.fc_time_us * 1000 + self.into_step_ns(), msg.ts1)

    # ---- parameters ---------------------------------------------------------------
    def _send_param(self, link, index: int) -> None:
        param = PARAMS[index]
        link.conn.mav.param_value_send(param.name.encode(), param_value(self.plant, param), mav.MAV_PARAM_TYPE_REAL32,
                                       len(PARAMS), index)

    def _on_param_request_list(self, link, msg) -> None:
        for i in range(len(PARAMS)):
            self._send_param(link, i)

    def _on_param_request_read(self, link, msg) -> None:
        i = find_param(msg.param_id, msg.param_index)
        if i is not None:
            self._send_param(link, i)

    def _on_param_set(self, link, msg) -> None:
        i = find_param(msg.param_id, -1)
        if i is None:
            self._reject("PARAM_SET of an unknown parameter")
            return
        refusal = set_param(self.plant, PARAMS[i], float(msg.param_value))
        if refusal is not None:
            self.plant.fc.events.append(refusal)
        self._send_param(link, i)
