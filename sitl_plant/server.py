"""``sitl-plant``: the plant as a process speaking MAVLink and publishing its camera on Zenoh.

One thread runs the step loop; pymavlink and Zenoh do the I/O. Each step k:

1. if a frame is due, render it, ``put`` it on ``<ns>/camera/image`` and send
   CAMERA_TRIGGER(time_usec = t_k, seq) on MAVLink;
2. send the telemetry due at t_k (HIGHRES_IMU carries time_usec = t_k);
3. wait, handling every incoming message as it arrives:
   * ``realtime``: until the wall clock reaches t_{k+1} (a late loop catches
     up; more than 0.5 s behind, it re-anchors and says so);
   * ``lockstep``: until a setpoint stamped for step k arrives
     (SET_ATTITUDE_TARGET.time_boot_ms = t_k in ms, or
     SET_ACTUATOR_CONTROL_TARGET.time_usec = t_k in us), on the steps that sent
     HIGHRES_IMU on an onboard link (the companion answers each IMU sample; at a
     lower IMU rate the steps between advance at once, the setpoint held). The companion answers
     a step it has nothing to command for (it has not found the landmarks yet) with a
     SET_ATTITUDE_TARGET that ignores every field. Until the first answer, step 0 is sent again
     every 0.2 s (telemetry and the same frame), so a companion can start; the run starts at the
     first answer given after a copy of step 0's frame went out with a subscriber on the camera key
     (Zenoh's matching status), so every run's companion has seen the same first frame (a peer
     that answers while nothing subscribes to the frames, a MAVLink-only client, starts the run
     1 s after its first answer). After that, a step unanswered for 10 ms (wall) has its
     IMU sample (ATTITUDE_QUATERNION, HIGHRES_IMU) sent again, in case it or its
     answer was lost (the companion answers a repeated sample with the setpoint it
     already computed for it), and a wait longer than ``lockstep_timeout_s``
     (wall) falls back to real-time pacing until answers resume (logged), or, with
     ``[clock] lockstep_timeout_action = "end"``, ends the run (exit code 4, the reason as a
     STATUSTEXT and a plant event). A slow link (each exchange waiting more than 10 ms on average
     over 2 s of wall time, e.g. 50 ms each way: 0.04x real time) is said once as a
     STATUSTEXT and a plant event, with the wait, and again when it is fast again; the status file
     carries ``lockstep_wait_ms``. A companion that answers every step after it has
     the frame of that step's CAMERA_TRIGGER makes the run deterministic.
     While the flight controller flies by itself and no setpoint can move the vehicle (AUTO_LAND or
     AUTO_RTL, or disarmed after a flight: the companion asked for LAND, or offboard was lost), a
     step waits for nothing: the run goes on as fast as the plant steps (frames still block on a
     slow subscriber), and waits again once the vehicle is armed in a mode that takes setpoints
     (both logged);
4. advance the plant one step.

Every physics step's truth, command and setpoint goes out in batches on
``<ns>/truth/steps`` (:mod:`sitl_plant.step_record`), at the rate of
``<ns>/truth/pose``. SIGHUP is logged and ignored.

Exit codes: 0 on SIGINT/SIGTERM or --duration reached, 2 bad arguments or
configuration, 3 a port or endpoint could not be opened, 4 a lockstep wait past
``lockstep_timeout_s`` with ``lockstep_timeout_action = "end"`` ended the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import select
import sys
import time
from contextlib import ExitStack

from ibvs_common import __version__
from ibvs_common.image_wire import ROS_COMPRESSED_FORMATS, ROS_PIXEL_FORMATS
from ibvs_common.logs import add_verbosity_flags, configure_logging, level_of
from ibvs_common.process import StopFlag, install_signals
from ibvs_common.signing import Signing, signing_of
from ibvs_common.tomlconfig import ConfigError
from sitl_plant.camera_publisher import CameraPublisher
from sitl_plant.config import load_plant_config, with_autopilot_rules
from sitl_plant.json_backend import ArduPilotJsonBackend
from sitl_plant.mavlink_server import MavlinkServer
from sitl_plant.plant import Plant
from sitl_plant.px4_hil_backend import Px4HilBackend
from sitl_plant.serve_loop import RunEnded, serve
from sitl_plant.step_record import step_row

__all__ = ["main", "MavlinkBackend"]

log = logging.getLogger("sitl_plant")
_FIRST_STEP_REPEAT_S = 0.2
_NO_CAMERA_START_S = 1.0
_LOCKSTEP_RESEND_S = 0.01
_IDLE_POLL_EVERY = 10
"""Lockstep steps that sent no IMU sample (a control rate below the physics rate) read their links
only every this many steps: the exchanges read them anyway, and an empty read costs as much as a step."""
_REALTIME_MAX_LAG_S = 0.5
_SLOW_EXCHANGE_S = 0.01
"""A lockstep exchange waiting longer than this for its answer on average (wall s) is a slow link."""
_WAIT_WINDOW_S = 2.0


def _wait(server: MavlinkServer, timeout_s: float, idle=lambda: None) -> None:
    """Block up to ``timeout_s`` for input on any link, then handle it; ``idle()`` first (liveness)."""
    idle()
    fds = server.fds()
    if timeout_s > 0 and fds:
        select.select(fds, [], [], timeout_s)
    elif timeout_s > 0:
        time.sleep(min(timeout_s, 0.001))
    server.poll()


class RealtimePacer:
    """Steps at the wall clock: step k ends at ``anchor + (k + 1) dt``; handles input meanwhile."""

    def __init__(self, server: MavlinkServer, step_s: float, stop: StopFlag, idle=lambda: None):
        self.server, self.step_s, self.stop, self.idle = server, step_s, stop, idle
        self.anchor = time.perf_counter()

    def into_step_ns(self, k: int) -> int:
        """Wall time since step ``k`` began (ns, 0 to one step)."""
        return int(min(max(time.perf_counter() - (self.anchor + k * self.step_s), 0.0), self.step_s) * 1e9)

    def wait_step(self, k: int, republish, frame_seen: bool = True) -> None:
        deadline = self.anchor + (k + 1) * self.step_s
        lag = time.perf_counter() - deadline
        if lag > _REALTIME_MAX_LAG_S:
            log.warning("realtime: %.2f s behind the wall clock, re-anchoring", lag)
            self.anchor += lag
            deadline += lag
        while not self.stop.requested:
            remaining = deadline - time.perf_counter()
            _wait(self.server, remaining, self.idle)
            if remaining <= 0:
                return


class LockstepPacer:
    """Steps when the setpoint stamped for the step has arrived (see the module docstring)."""

    def __init__(self, server: MavlinkServer, step_s: float, timeout_s: float, stop: StopFlag, idle=lambda: None,
                 setpoints_matter=lambda: True, timeout_action: str = "realtime", say=lambda text: None):
        """``setpoints_matter()``: whether a setpoint can move the vehicle now (else no step waits);
        ``timeout_action``: ``realtime`` or ``end`` (:class:`~sitl_plant.config.Clock`);
        ``say(text)``: tell the peers (a STATUSTEXT and a plant event)."""
        self.server, self.step_s, self.timeout_s, self.stop, self.idle = server, step_s, timeout_s, stop, idle
        self.setpoints_matter, self.timeout_action, self.say = setpoints_matter, timeout_action, say
        self.started = False
        self.free_running = False
        self.flying_itself = False
        self.resent = 0
        self.wait_ms: float | None = None  # mean wall wait of an exchange for its answer, over the last window
        self.slow = False
        self._window: tuple[float, int, float, int] | None = None  # start (wall s), its step, seconds waited, exchanges

    def _slow_note(self) -> str:
        return f"; the link was slow: {self.wait_ms:g} ms per exchange" if self.slow else ""

    def _waited(self, seconds: float, k: int) -> None:
        """Count one exchange's wait; once per window, the mean, said when a link turns slow or fast."""
        now = time.perf_counter()
        if self._window is None:
            self._window = (now, k, 0.0, 0)
        start, k0, waited, exchanges = self._window
        waited, exchanges = waited + seconds, exchanges + 1
        if now - start < _WAIT_WINDOW_S:
            self._window = (start, k0, waited, exchanges)
            return
        self._window = (now, k, 0.0, 0)
        mean = waited / exchanges
        self.wait_ms = round(mean * 1e3, 2)
        if (mean > _SLOW_EXCHANGE_S) != self.slow:
            self.slow = not self.slow
            rtf = (k - k0) * self.step_s / (now - start)
            # a STATUSTEXT holds 50 characters
            self.say(f"lockstep slow: {mean * 1e3:.0f} ms/exchange, {rtf:.2g}x real time" if self.slow
                     else f"lockstep fast again: {mean * 1e3:.1f} ms/exchange, {rtf:.2g}x")

    def _answered(self, k: int) -> bool:
        return self.server.answered_step is not None and self.server.answered_step >= k

    def _start(self, republish, frame_seen: bool) -> None:
        """Step 0 until it is answered after its frame could be seen (``frame_seen``: the first copy
        had a subscriber, or there is no frame): ``republish()`` sends the step again (the same
        frame) and returns whether its frame had a subscriber. A peer that answers while nobody
        subscribes to the frames (a MAVLink-only client) starts the run 1 s after its first answer."""
        seen_at = 0 if frame_seen else None  # the answers counted when a copy of the frame was seen
        first_answer_s = None
        last = time.perf_counter()
        while not self.stop.requested and (seen_at is None or self.server.answers <= seen_at):
            now = time.perf_counter()
            if seen_at is None and self.server.answers:
                first_answer_s = first_answer_s or now
                if now - first_answer_s >= _NO_CAMERA_START_S:
                    log.info("lockstep: step 0 answered with no subscriber to the frames for %g s: starting",
                             _NO_CAMERA_START_S)
                    break
            if now - last >= _FIRST_STEP_REPEAT_S:
                answers = self.server.answers
                if republish() and seen_at is None:
                    seen_at = answers
                last = time.perf_counter()
            _wait(self.server, 0.01, self.idle)
        self.started = True

    def wait_step(self, k: int, republish, frame_seen: bool = True) -> None:
        """Wait for step ``k``'s answer (the module docstring); ``republish()`` sends the step again."""
        begin = time.perf_counter()
        if not self.started:
            self._start(republish, frame_seen)
            return
        if self.setpoints_matter() == self.flying_itself:
            self.flying_itself = not self.flying_itself
            log.info("lockstep: %s at step %d", "the flight controller flies by itself (no setpoint moves the vehicle): "
                     "stepping without waiting" if self.flying_itself else "setpoints matter again: waiting for them", k)
        if not self.server.imu_sent or self.flying_itself:  # nothing to answer at this step: the last setpoint holds
            if k % _IDLE_POLL_EVERY == 0:  # input waits for the next exchange, or at most this many steps
                self.server.poll()
            return
        deadline = begin + (self.step_s if self.free_running else self.timeout_s)
        resend_at = begin + _LOCKSTEP_RESEND_S
        while not self.stop.requested and not self._answered(k) and self.setpoints_matter():  # LAND asked for meanwhile
            now = time.perf_counter()
            remaining = deadline - now
            if remaining <= 0:
                if self.timeout_action == "end":
                    self.say(f"lockstep: no setpoint in {self.timeout_s:g} s: run ended")
                    raise RunEnded(f"lockstep: no setpoint for step {k} within {self.timeout_s:g} s (wall; "
                                   f"lockstep_timeout_action = end){self._slow_note()}")
                if not self.free_running:
                    log.warning("lockstep: no setpoint for step %d within %.3f s; real-time pacing until answers resume", k, self.timeout_s)
                    self.free_running = True
                return
            if now >= resend_at and not self.free_running:
                self.server.resend_imu()
                self.resent += 1
                if self.resent == 1:
                    log.info("lockstep: step %d unanswered for %.0f ms, its IMU sample sent again (a packet lost?; counted)",
                             k, _LOCKSTEP_RESEND_S * 1e3)
                resend_at = now + _LOCKSTEP_RESEND_S
            _wait(self.server, min(remaining, max(0.0, resend_at - now)), self.idle)
        if self._answered(k):
            self._waited(time.perf_counter() - begin, k)
            if self.free_running:
                log.info("lockstep: answers resumed at step %d", k)
                self.free_running = False


class MavlinkBackend:
    """The serve loop's strategy (:class:`sitl_plant.serve_loop.Backend`) with the plant as the
    flight controller: one physics step per :meth:`run_once`, paced by the clock (module docstring)."""

    def __init__(self, plant: Plant, signing: Signing | None = None):
        self.plant, self.signing = plant, signing
        self.truth_every = max(1, round(1.0 / (plant.config.telemetry.position_rate_hz * plant.step_s)))

    def open(self, stack: ExitStack) -> None:
        m = self.plant.config.mavlink
        self.server = MavlinkServer(m.urls, self.plant, self.signing, m.gcs_urls)
        stack.callback(self.server.close)

    def start(self, camera: CameraPublisher, stop: StopFlag, report) -> str:
        config, plant = self.plant.config, self.plant
        self.camera = camera
        self.server.event_listeners.append(camera.publish_event)
        if config.clock.mode == "lockstep":
            self.pacer = LockstepPacer(self.server, plant.step_s, config.clock.lockstep_timeout_s, stop, report,
                                       setpoints_matter=plant.setpoints_matter,
                                       timeout_action=config.clock.lockstep_timeout_action, say=self._say)
        else:
            self.pacer = RealtimePacer(self.server, plant.step_s, stop, report)
            self.server.into_step_ns = lambda: self.pacer.into_step_ns(plant.k)
        m = config.mavlink
        return f"autopilot={m.autopilot} clock={config.clock.mode} mavlink={','.join(m.urls)} gcs={','.join(m.gcs_urls) or 'none'}"

    def _say(self, text: str) -> None:
        """``text`` to the peers now: a STATUSTEXT on every link and a plant event on Zenoh."""
        log.warning("%s", text)
        self.plant.fc.events.append(text)
        self.server.send_statustexts()

    def status(self) -> dict:
        wait = {"lockstep_wait_ms": self.pacer.wait_ms} if isinstance(self.pacer, LockstepPacer) else {}
        return {"armed": self.plant.fc.armed, "mode": self.plant.fc.mode.value, **wait}

    def run_once(self) -> None:
        """One physics step: the frame and telemetry due, the pacer's wait (handling input), the step."""
        plant, server, camera = self.plant, self.server, self.camera
        taken_ns = time.monotonic_ns()  # the exposure on this computer's clock, for frames stamped "monotonic"
        frame = plant.render() if plant.frame_due() else None
        monotonic_stamps = plant.config.frames.stamps == "monotonic"

        def publish(frame=frame, k=plant.k) -> bool:
            """Send step ``k``'s frame and telemetry; whether the frame had a subscriber (True if none is due)."""
            seen = True
            if frame is not None:
                seen = camera.subscribed()
                camera.publish_frame(frame if not monotonic_stamps else dataclasses.replace(frame, stamp_ns=taken_ns))
                server.camera_trigger(plant.fc_time_us, frame.seq)
            server.send_step()
            if k % self.truth_every == 0:
                camera.publish_truth(plant)
            return seen

        with server.one_write_per_link():
            seen = publish()
        self.pacer.wait_step(plant.k, publish, seen)
        began_s, state = plant.time_s, plant.state
        plant.advance()
        camera.record_step(step_row(began_s, state, plant), self.truth_every)

    def finish(self) -> str:
        self.server.send_statustexts()
        plant = self.plant
        return (f"setpoints={plant.fc.setpoints_received} rejected={dict(self.server.rejected.counts)} "
                f"touchdowns={plant.touchdown_speeds_m_s}")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl-plant", description="Quadrotor plant speaking MAVLink, camera on Zenoh.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--config", help="plant TOML (default: built-in defaults)")
    parser.add_argument("--case", help="case TOML: world and start pose (default: on the ground below Point A)")
    parser.add_argument("--mavlink", action="append", metavar="URL",
                        help="onboard link (the companion), repeatable; pymavlink URL (udpin:, udpout:, tcpin:, ...); "
                             "default udpout:127.0.0.1:14540")
    gcs = parser.add_mutually_exclusive_group()
    gcs.add_argument("--gcs", action="append", metavar="URL",
                     help="ground-station link at ground-station rates, repeatable; default udpout:127.0.0.1:14550 (QGroundControl)")
    gcs.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    parser.add_argument("--autopilot", choices=["px4", "ardupilot"], help="the flight stack to play (default px4)")
    parser.add_argument("--physics-backend", choices=["mavlink", "ardupilot-json", "px4-hil"], default="mavlink",
                        help="mavlink: the plant is the flight controller (default); ardupilot-json: physics and camera "
                             "behind a real ArduPilot SITL (arducopter --model JSON), which is the flight controller; "
                             "px4-hil: physics, sensors and camera as a real PX4 SITL's external simulator (PX4 connects "
                             "to --hil-port), PX4 the flight controller")
    parser.add_argument("--json-address", default="127.0.0.1", help="ardupilot-json: address to listen on (default 127.0.0.1)")
    parser.add_argument("--json-port", type=int, default=9002, help="ardupilot-json: UDP port ArduPilot sends to (default 9002)")
    parser.add_argument("--relay-fc", metavar="URL",
                        help="ardupilot-json, px4-hil: relay the flight controller's companion link, keeping the companion in the "
                             "lockstep: the flight controller's side (ArduPilot: udpin:127.0.0.1:P for its --serial0 "
                             "udpclient:127.0.0.1:P; PX4: udpin:127.0.0.1:14540, its onboard link); with --relay-companion")
    parser.add_argument("--relay-companion", metavar="URL",
                        help="ardupilot-json, px4-hil: the companion's side of the relayed link (e.g. udpout:127.0.0.1:Q)")
    parser.add_argument("--hil-address", default="127.0.0.1", help="px4-hil: address to listen on (default 127.0.0.1)")
    parser.add_argument("--hil-port", type=int, default=4560, help="px4-hil: TCP port PX4 connects to (default 4560)")
    parser.add_argument("--frame", choices=["+", "x"], default="+",
                        help="ardupilot-json, px4-hil: the quad frame (ArduCopter's and PX4's motor numbering)")
    parser.add_argument("--clock", choices=["lockstep", "realtime"])
    parser.add_argument("--lockstep-timeout", type=float, metavar="S",
                        help="the longest lockstep wait for a setpoint (s, wall; default 0.1)")
    parser.add_argument("--lockstep-timeout-action", choices=["realtime", "end"],
                        help="after a longer wait: pace by the wall clock until answers resume (default), or end the run (exit 4)")
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447, repeatable")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="repeatable")
    parser.add_argument("--zenoh-mode", choices=["peer", "client", "router"])
    parser.add_argument("--namespace", help="Zenoh key prefix (default ibvs)")
    parser.add_argument("--frame-encoding", choices=["raw", "jpeg", "ros2"])
    parser.add_argument("--ros2-format", choices=ROS_PIXEL_FORMATS + ROS_COMPRESSED_FORMATS,
                        help="with --frame-encoding ros2: the Image encoding, or jpeg/png (CompressedImage)")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file")
    parser.add_argument("--duration", type=float, help="stop after this much sim time (s)")
    add_verbosity_flags(parser)
    parser.add_argument("--log-file", help="also append the log lines to this file")
    parser.add_argument("--status-file", help="rewritten about once a second: liveness for a container HEALTHCHECK")
    return parser


def _overrides(args) -> dict[str, dict]:
    """The command line's flags as config overrides (a flag not given changes nothing)."""
    client_only = args.zenoh_mode == "client" and args.zenoh_listen is None
    return {
        "mavlink": {"urls": args.mavlink, "gcs_urls": [] if args.no_gcs else args.gcs, "autopilot": args.autopilot,
                    "signing_key_file": args.signing_key},
        "clock": {"mode": args.clock, "lockstep_timeout_s": args.lockstep_timeout,
                  "lockstep_timeout_action": args.lockstep_timeout_action},
        "zenoh": {"listen": [] if client_only else args.zenoh_listen, "connect": args.zenoh_connect, "mode": args.zenoh_mode,
                  "namespace": args.namespace},
        "frames": {"encoding": args.frame_encoding, "ros2_format": args.ros2_format},
    }


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_logging(level_of(args), args.log_file)
    try:
        config = with_autopilot_rules(load_plant_config(args.config, args.case, _overrides(args)))
        m = config.mavlink
        signing = signing_of(m.signing_key_file, m.signing_state_file, m.signing_unsigned, "plant")  # read once; bad: exit 2
    except (ConfigError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    stop = StopFlag()
    install_signals(stop, log, "the plant has no reloadable settings; restart it to apply a new config")
    plant = Plant(config)
    relay = (args.relay_fc, args.relay_companion) if args.relay_fc or args.relay_companion else None
    if relay is not None and None in relay:
        log.error("--relay-fc and --relay-companion go together")
        return 2
    if relay is not None and args.physics_backend not in ("ardupilot-json", "px4-hil"):
        log.error("--relay-fc needs --physics-backend ardupilot-json or px4-hil (a flight controller of its own)")
        return 2
    if args.physics_backend == "ardupilot-json":
        backend = ArduPilotJsonBackend(plant, args.json_address, args.json_port, args.frame, relay)
    elif args.physics_backend == "px4-hil":
        backend = Px4HilBackend(plant, args.hil_address, args.hil_port, args.frame, relay_urls=relay)
    else:
        backend = MavlinkBackend(plant, signing)
    return serve(plant, backend, stop, args.duration, args.status_file)


if __name__ == "__main__":
    sys.exit(main())
