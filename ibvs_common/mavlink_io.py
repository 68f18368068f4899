"""Opening MAVLink 2 links with pymavlink, and loading signing keys.

``open_link(url, ...)`` takes any pymavlink connection string: ``udpin:HOST:PORT``
(listen; replies go to every peer heard), ``udpout:HOST:PORT``, ``tcpin:``,
``tcp:``, serial devices (``/dev/ttyACM0,921600``). MAVLink 2 framing is forced
(``MAVLINK20=1`` before pymavlink loads, and the common dialect).

Signing key files hold either 64 hex digits (the 32-byte key) or a passphrase,
hashed with SHA-256 as MAVProxy's ``signing setup`` does.
"""

from __future__ import annotations

import errno
import hashlib
import os
import logging
import socket
import stat
import string
import struct
import time
from contextlib import contextmanager
from pathlib import Path

from ibvs_common.log_file import LogFile

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

__all__ = ["mavutil", "open_link", "lean_post_message", "load_signing_key", "MAVLINK_DIALECT", "px4_custom_mode", "Tlog", "UdpPeers", "MAX_UDP_PEERS", "bad_data_reason", "one_write_per_link",
           "NO_COMMAND_TYPE_MASK"]

MAVLINK_DIALECT = "common"
NO_COMMAND_TYPE_MASK = 0b11000111
"""SET_ATTITUDE_TARGET's type_mask with the body rates, the thrust and the attitude all ignored: a
message that commands nothing. A lockstep companion answers with it the IMU samples it has no
setpoint for (it has not found the landmarks yet), so the lockstep plant's clock goes on."""


log = logging.getLogger("ibvs_common.mavlink_io")
_MAX_KEY_FILE_BYTES = 4096


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode: ``main << 16 | sub << 24``."""
    return (main << 16) | (sub << 24)

_UDP_BUFFER_BYTES = 4 << 20
MAX_UDP_PEERS = 8
"""Senders a listening UDP link answers at once (ground stations, companions, MAVProxy ...)."""
UDP_PEER_EXPIRY_S = 10.0


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte signing key of a key file: 32 raw bytes (not all printable), 64 hex digits, or a
    passphrase (its SHA-256, as MAVProxy's ``signing setup`` makes one). ValueError naming the file
    if it is missing, empty, not a regular file (a FIFO is refused without being opened: reading
    one would wait for a writer), larger than 4 KiB, or not text; a key file others may read is
    warned about."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"cannot read signing key file {path}: {exc.strerror or exc}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"signing key file {path} is not a regular file (a FIFO, a device or a folder): not read")
    if st.st_size > _MAX_KEY_FILE_BYTES:
        raise ValueError(f"signing key file {path} is {st.st_size} bytes: a key file holds at most {_MAX_KEY_FILE_BYTES}")
    if st.st_mode & 0o044:
        log.warning("event=signing_key_readable path=%s reason=\"others can read the signing key file: chmod 600 it\"", path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read signing key file {path}: {exc.strerror or exc}") from exc
    if len(data) == 32 and not all(32 <= b < 127 for b in data):
        return data  # a raw key
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ValueError(f"signing key file {path} is neither 32 raw bytes, 64 hex digits nor a text passphrase") from None
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode()).digest()


def lean_post_message(link, msg) -> None:
    """What a link does with each message it parsed: stamp it and note its system (at most 256,
    which ``recv_match`` needs), nothing more.

    pymavlink's own ``post_message`` books every message into per-link state that grows with
    whatever a peer sends: the last message of every type per system, one more entry per distinct
    instance-field value, and every PARAM_VALUE name and value ever seen (1.4 kB per input of the
    fuzz suite's random traffic). Nothing here reads that state."""
    msg._posted = True
    msg._timestamp = time.time()
    system = msg.get_srcSystem()
    if system not in link.sysid_state:
        link.sysid_state[system] = mavutil.mavfile_state()


def open_link(url: str, source_system: int, source_component: int, signing=None, several_clients: bool = True):
    """A pymavlink ``mavfile`` for ``url``; with a :class:`ibvs_common.signing.Signing`, outgoing
    messages are signed and unsigned or wrongly signed incoming ones are refused (they surface as
    BAD_DATA "REASON: signature refused"). A ``tcpin:`` link serves several clients
    (:class:`~ibvs_common.tcp_server_link.TcpServerLink`) unless ``several_clients`` is False
    (pymavlink's one-client server)."""
    if url.startswith("tcpin:") and several_clients:
        from ibvs_common.tcp_server_link import TcpServerLink  # it builds on this module's pymavlink

        mavutil.set_dialect(MAVLINK_DIALECT)
        link = TcpServerLink(url[len("tcpin:"):], source_system, source_component)
    else:
        link = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component, dialect=MAVLINK_DIALECT, autoreconnect=True
        )
        link.post_message = lambda msg: lean_post_message(link, msg)
    link.WIRE_PROTOCOL_VERSION = "2.0"
    if isinstance(getattr(link, "port", None), socket.socket) and link.port.type == socket.SOCK_DGRAM:
        # 1 kHz telemetry arrives in bursts: the default ~200 kB buffer drops datagrams behind a busy reader
        link.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_BUFFER_BYTES)
        link.port.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _UDP_BUFFER_BYTES)
        if getattr(link, "udp_server", False):
            UdpPeers(link).install()
    if signing is not None:
        signing.attach(link)
    return link


_BAD_DATA_KINDS = (("signature refused", None), ("invalid signature", "bad signature"), ("crc", "bad CRC"),
                   ("prefix", "bad prefix"), ("length", "bad length"), ("incompat_flags", "bad incompat flags"),
                   ("unpack", "unpackable packet"), ("instantiate", "unpackable packet"), ("unknown", "unknown message"))


@contextmanager
def one_write_per_link(conns):
    """What is sent on each pymavlink connection of ``conns`` inside goes out as one write per
    connection: on UDP one datagram per step, as PX4's and ArduPilot's MAVLink modules pack theirs
    (a receiver parses the packets of a datagram in order), so a lockstep step wakes its peer once,
    not once per packet. Both pymavlink's ``send()`` and the fast path end in ``conn.write(packet)``;
    inside, that write collects instead."""
    pending = []
    for conn in conns:
        chunks: list[bytes] = []
        conn.write = chunks.append
        pending.append((conn, chunks))
    try:
        yield
    finally:
        for conn, chunks in pending:
            del conn.write  # the class's own write again
            if chunks:
                conn.write(b"".join(chunks))


def bad_data_reason(text: str) -> str:
    """pymavlink's BAD_DATA reason as ``KIND: detail``, KIND from a small fixed set (``bad CRC``,
    ``bad signature``, ...; the signing refusals keep theirs), so counting by kind stays bounded
    whatever the detail (pymavlink puts message ids and CRC values in it)."""
    lowered = text.lower()
    for needle, kind in _BAD_DATA_KINDS:
        if needle in lowered:
            return text if kind is None else f"{kind}: {text}"
    return f"bad data: {text}"


class UdpPeers:
    """Who a listening (``udpin``) link answers: at most :data:`MAX_UDP_PEERS` senders, each
    admitted only by a MAVLink packet that parsed (and, on a signed link, verified), forgotten
    after :data:`UDP_PEER_EXPIRY_S` of silence when the table is full.

    pymavlink's own ``udpin`` adds every datagram's sender to its reply list for good and sends
    every packet to all of them: a thousand one-byte datagrams from as many ports made each
    outgoing packet a thousand ``sendto`` calls. Here an unknown sender costs one parse and no
    state; a full table refuses newcomers (:attr:`refused` counts them)."""

    def __init__(self, link):
        self.link = link
        self.sender = None
        self.refused = 0

    def install(self) -> None:
        link = self.link
        self._post_message = link.post_message
        link.recv = self.recv
        link.post_message = self.post_message
        link.peers = self

    def recv(self, n=None) -> bytes:
        try:
            data, self.sender = self.link.port.recvfrom(65535)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.ECONNREFUSED):
                return b""
            raise
        return data

    def post_message(self, msg) -> None:
        if msg.get_type() != "BAD_DATA" and self.sender is not None:
            self.admit(self.sender, time.monotonic())
        self._post_message(msg)

    def admit(self, sender, now: float) -> bool:
        """Note that ``sender`` spoke MAVLink at ``now`` (monotonic s); False if the table is full."""
        clients, alive = self.link.clients, self.link.clients_last_alive
        if sender not in clients and len(clients) >= MAX_UDP_PEERS:
            for stale in [a for a in clients if now - alive[a] > UDP_PEER_EXPIRY_S]:
                clients.discard(stale)
                alive.pop(stale, None)
        if sender not in clients and len(clients) >= MAX_UDP_PEERS:
            self.refused += 1
            return False
        clients.add(sender)
        alive[sender] = now
        return True


class Tlog:
    """A MAVLink telemetry log (``.tlog``) of links, both directions, as MAVProxy and QGroundControl
    write it: each packet after an 8-byte big-endian timestamp (us since the Unix epoch, wall clock).
    ``mavlogdump.py``, MAVExplorer and UAV Log Viewer read it. Appends, so a reopened link keeps one file;
    a full disk pauses it (:class:`~ibvs_common.log_file.LogFile`), never a send."""

    def __init__(self, path: str | Path):
        self.file = LogFile(path)  # a full disk pauses the log, never a send (ibvs_common.log_file)

    def attach(self, link) -> None:
        """Log every message ``link`` sends; :meth:`write` logs a received one (pymavlink's own
        ``logfile`` hook is skipped by its UDP links)."""
        link.mav.set_send_callback(self.write)

    def write(self, msg) -> None:
        """Log ``msg`` (written within half a second, whole, or dropped and counted on a failing
        disk; BAD_DATA is not a packet and is not logged)."""
        if msg.get_type() != "BAD_DATA":
            self.file.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + msg.get_msgbuf())

    def close(self) -> None:
        self.file.close()
