"""Real processes for tests: free loopback ports, the plant as a subprocess, pymavlink peers.

Every process started here is ended (SIGTERM, then SIGKILL after 5 s) when its
context exits, and its stderr is kept for the failure message.
"""

from __future__ import annotations

import socket
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from ibvs_common.mavlink_io import open_link
from ibvs_sitl.child_process import ChildProcess, free_port

ROOT = Path(__file__).resolve().parent.parent


def free_tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


class Process(ChildProcess):
    """A test's child process, logging to a temporary file that :meth:`stop` removes (its text kept)."""

    def __init__(self, args: list[str], cwd: Path | None = None, env: dict | None = None):
        log = tempfile.NamedTemporaryFile(prefix="proc-", suffix=".log", delete=False)
        log.close()
        self._final_output: str | None = None
        super().__init__(Path(args[2] if len(args) > 2 else args[0]).name, args, Path(log.name), env, cwd)

    def output(self) -> str:
        return self._final_output if self._final_output is not None else super().output()

    def stop(self, timeout_s: float = 5.0) -> int:
        code = super().stop(timeout_s)
        if self._final_output is None:
            self._final_output = super().output()
            self.log_path.unlink(missing_ok=True)
        return code


@contextmanager
def running(args: list[str], **kwargs):
    proc = Process(args, **kwargs)
    try:
        yield proc
    finally:
        proc.stop()


def plant_args(mavlink_port: int, zenoh_port: int, *extra: str) -> list[str]:
    """A plant listening on ``mavlink_port`` (unless ``extra`` gives a ``--mavlink`` of its own), no
    ground-station link unless ``extra`` gives one."""
    gcs = () if any(a.startswith("--gcs") for a in extra) else ("--no-gcs",)
    onboard = () if "--mavlink" in extra else ("--mavlink", f"udpin:127.0.0.1:{mavlink_port}")
    return [sys.executable, "-m", "sitl_plant.server", *onboard, "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", *gcs, *extra]


def wait_for(link, kind: str, timeout_s: float = 10.0, condition=lambda m: True):
    """The first message of ``kind`` satisfying ``condition`` within ``timeout_s``, else AssertionError."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv_match(type=kind, blocking=True, timeout=0.05)
        if msg is not None and condition(msg):
            return msg
    raise AssertionError(f"no {kind} within {timeout_s} s")


def pymavlink_peer(url: str, system: int, component: int, signing_key: bytes | None = None, link_id: int = 0):
    """A pymavlink link; with a key it signs and checks with pymavlink's own signing (a peer that
    shares none of :mod:`ibvs_common.signing`), unsigned input refused."""
    link = open_link(url, system, component)
    if signing_key is not None:
        link.setup_signing(signing_key, sign_outgoing=True, link_id=link_id)
    return link


def gcs_link(port: int, system: int = 255, component: int = 190, signing_key: bytes | None = None, link_id: int = 0):
    """A pymavlink peer of a plant that listens (udpin) on ``port``; call :func:`hello` to be heard."""
    return pymavlink_peer(f"udpout:127.0.0.1:{port}", system, component, signing_key, link_id)


def hello(link, timeout_s: float = 15.0):
    """Send heartbeats until the plant's HEARTBEAT arrives (a udpin plant answers whoever it heard)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.mav.heartbeat_send(6, 8, 0, 0, 0)
        msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if msg is not None and msg.get_srcSystem() == 1:
            return msg
    raise AssertionError(f"no HEARTBEAT from the plant within {timeout_s} s")


def forged_signed_packet(system: int, component: int, link_id: int = 0) -> bytes:
    """A HEARTBEAT as from ``system``/``component`` with the signed flag, a valid CRC, a garbage
    signature (a random key) and the largest timestamp, 2^48-1: the packet that locked
    pymavlink's own signature check."""
    import os

    from ibvs_common.mavlink_io import mavutil

    class Wire:
        data = b""

        def write(self, data):
            self.data += data

    encoder = mavutil.mavlink.MAVLink(Wire(), srcSystem=system, srcComponent=component)
    encoder.signing.secret_key, encoder.signing.sign_outgoing = os.urandom(32), True
    encoder.signing.link_id, encoder.signing.timestamp = link_id, (1 << 48) - 1
    encoder.heartbeat_send(6, 8, 0, 0, 0)
    return encoder.file.data


def captured_packets(link) -> list[bytes]:
    """Every packet ``link`` sends from now on, as bytes on the wire (signature included)."""
    packets: list[bytes] = []
    link.mav.set_send_callback(lambda msg: packets.append(bytes(msg.get_msgbuf())))
    return packets


class DelayProxy:
    """A UDP relay that holds every datagram ``delay_s`` each way and drops a fraction ``loss`` of
    them (seeded): a slow or lossy radio link between a client (a udpout that sends to
    :attr:`port`) and a server on ``target_port``. Used as a context manager; its thread ends on exit."""

    def __init__(self, target_port: int, delay_s: float, loss: float = 0.0, seed: int = 1):
        import heapq
        import random
        import threading

        self._heapq, self.delay_s, self.loss, self._random = heapq, delay_s, loss, random.Random(seed)
        self.dropped = 0
        self.client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client_side.bind(("127.0.0.1", 0))
        self.server_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.server_side.connect(("127.0.0.1", target_port))
        self.port = self.client_side.getsockname()[1]
        self._client = None
        self._queue: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(5.0)
        self.client_side.close()
        self.server_side.close()

    def _run(self) -> None:
        import select

        seq = 0
        while not self._stop.is_set():
            timeout = max(0.0, self._queue[0][0] - time.monotonic()) if self._queue else 0.01
            ready, _, _ = select.select([self.client_side, self.server_side], [], [], min(timeout, 0.01))
            for sock in ready:
                try:
                    data, sender = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.client_side:
                    self._client = sender
                if self.loss and self._random.random() < self.loss:
                    self.dropped += 1
                    continue
                seq += 1
                self._heapq.heappush(self._queue, (time.monotonic() + self.delay_s, seq, sock is self.client_side, data))
            while self._queue and self._queue[0][0] <= time.monotonic():
                _, _, upstream, data = self._heapq.heappop(self._queue)
                try:
                    if upstream:
                        self.server_side.send(data)
                    elif self._client is not None:
                        self.client_side.sendto(data, self._client)
                except OSError:
                    pass


@contextmanager
def plant_truth_and_frames(zenoh_port: int, namespace: str = "ibvs"):
    """A Zenoh session on a plant's ``zenoh_port``: yields (truth poses as dicts, frame sizes in
    bytes), the lists filling as they arrive."""
    import json

    from ibvs_common import topics
    from ibvs_common.zenoh_session import open_session

    truth, frames = [], []
    with open_session("peer", connect=[f"tcp/127.0.0.1:{zenoh_port}"]) as session:
        session.declare_subscriber(topics.truth_pose(namespace), lambda s: truth.append(json.loads(s.payload.to_bytes())))
        session.declare_subscriber(topics.camera_image(namespace), lambda s: frames.append(len(s.payload.to_bytes())))
        time.sleep(0.5)
        yield truth, frames
