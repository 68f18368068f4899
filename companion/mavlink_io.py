"""Opening MAVLink 2 links with pymavlink, and loading signing keys.

``open_link(url, ...)`` takes any pymavlink connection string: ``udpin:HOST:PORT``
(listen; replies go to every peer heard), ``udpout:HOST:PORT``, ``tcpin:``,
``tcp:``, serial devices (``/dev/ttyACM0,921600``). MAVLink 2 framing is forced
(``MAVLINK20=1`` before pymavlink loads, and the common dialect).

Signing key files hold either 64 hex digits (the 32-byte key) or a passphrase,
hashed with SHA-256 as MAVProxy's ``signing setup`` does.
"""

from __future__ import annotations

import hashlib
import os
import socket
import string
import struct
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

__all__ = ["mavutil", "open_link", "load_signing_key", "MAVLINK_DIALECT", "px4_custom_mode", "Tlog"]

MAVLINK_DIALECT = "common"


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode: ``main << 16 | sub << 24``."""
    return (main << 16) | (sub << 24)

_UDP_BUFFER_BYTES = 4 << 20


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte signing key of a key file (hex or passphrase); ValueError if empty or unreadable."""
    try:
        text = Path(path).read_text().strip()
    except OSError as exc:
        raise ValueError(f"cannot read signing key file {path}: {exc}") from exc
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode()).digest()


def open_link(url: str, source_system: int, source_component: int, signing_key: bytes | None = None):
    """A pymavlink ``mavfile`` for ``url``; with a key, outgoing messages are signed and unsigned
    or wrongly signed incoming ones are rejected (they surface as BAD_DATA "Invalid signature")."""
    link = mavutil.mavlink_connection(
        url, source_system=source_system, source_component=source_component, dialect=MAVLINK_DIALECT, autoreconnect=True
    )
    link.WIRE_PROTOCOL_VERSION = "2.0"
    if isinstance(getattr(link, "port", None), socket.socket) and link.port.type == socket.SOCK_DGRAM:
        # 1 kHz telemetry arrives in bursts: the default ~200 kB buffer drops datagrams behind a busy reader
        link.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_BUFFER_BYTES)
        link.port.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _UDP_BUFFER_BYTES)
    if signing_key is not None:
        link.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=None)
    return link


class Tlog:
    """A MAVLink telemetry log (``.tlog``) of links, both directions, as MAVProxy and QGroundControl
    write it: each packet after an 8-byte big-endian timestamp (us since the Unix epoch, wall clock).
    ``mavlogdump.py``, MAVExplorer and UAV Log Viewer read it. Appends, so a reopened link keeps one file."""

    def __init__(self, path: str | Path):
        self.file = open(path, "ab")

    def attach(self, link) -> None:
        """Log every message ``link`` sends; :meth:`write` logs a received one (pymavlink's own
        ``logfile`` hook is skipped by its UDP links)."""
        link.mav.set_send_callback(self.write)

    def write(self, msg) -> None:
        """Log ``msg`` now (BAD_DATA is not a packet and is not logged)."""
        if not self.file.closed and msg.get_type() != "BAD_DATA":
            self.file.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + msg.get_msgbuf())

    def close(self) -> None:
        self.file.close()
