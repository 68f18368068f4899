"""A listening TCP MAVLink link (``tcpin:HOST:PORT``) that serves several clients, as MAVProxy's
and mavlink-router's TCP servers do, and cannot be held by a silent one.

pymavlink's own ``mavtcpin`` listens with a backlog of 1 and accepts a client only while none is
connected: one connection that never sends a byte keeps every real client out. Here:

* up to :data:`MAX_TCP_CLIENTS` clients at once; what the link sends goes to every one of them,
  what they send is read in turn, each client's bytes framed by its own parser, so that the
  link's own parser (signing, BAD_DATA counts, the fast path's checks) sees each client's packets
  whole and in order, never two clients' bytes in one frame;
* a client that sends no MAVLink packet the link accepts (parsed and, on a signed link,
  verified) within :data:`TCP_HELLO_S` of connecting is dropped, and a client that stops reading
  its telemetry (its socket's send buffer full) too: the link never waits for one;
* a newcomer to a full table takes the place of the oldest client that has not spoken yet, or of
  one silent for :data:`TCP_CLIENT_EXPIRY_S`; otherwise it is refused (closed at once).

``fd`` is a selector's descriptor that is readable when a client has data or a connection waits,
so ``select`` on it works as on any pymavlink link. Counts: :attr:`TcpServerLink.dropped` by
reason (``dropped.counts``, newcomers refused under ``refused``; the first of each reason is logged).
"""

from __future__ import annotations

import logging
import selectors
import socket
import time
from dataclasses import dataclass, field

from ibvs_common.logs import OnceLog, reason_key
from ibvs_common.mavlink_io import lean_post_message, mavutil

__all__ = ["TcpServerLink", "MAX_TCP_CLIENTS", "TCP_HELLO_S", "TCP_CLIENT_EXPIRY_S"]

log = logging.getLogger("ibvs_common.tcp_server_link")

MAX_TCP_CLIENTS = 8
TCP_HELLO_S = 3.0
"""A client must send an accepted MAVLink packet within this long of connecting (s, monotonic)."""
TCP_CLIENT_EXPIRY_S = 10.0
"""A client silent this long gives its place to a newcomer when the table is full (s)."""
_READ_BYTES = 65536


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    address: tuple
    connected_s: float
    parser: object = field(repr=False)
    pending: bytearray = field(default_factory=bytearray)  # bytes read, not yet handed to the link
    spoke_s: float | None = None  # when the link last accepted a packet of this client


class TcpServerLink(mavutil.mavtcpin):
    """pymavlink's ``mavtcpin`` for ``HOST:PORT``, serving up to :data:`MAX_TCP_CLIENTS` clients."""

    def __init__(self, device: str, source_system: int = 255, source_component: int = 0):
        super().__init__(device, source_system=source_system, source_component=source_component)
        self.listen.listen(MAX_TCP_CLIENTS)
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.listen, selectors.EVENT_READ)
        self.fd = self.selector.fileno()
        self.clients: dict[socket.socket, _Client] = {}
        self.current: _Client | None = None  # whose bytes the link's parser holds
        self.dropped = OnceLog(log)  # counts by reason; logs the first of each

    # ---- clients --------------------------------------------------------------------------
    def _accept(self, now: float) -> None:
        try:
            sock, address = self.listen.accept()
        except OSError:
            return
        if len(self.clients) >= MAX_TCP_CLIENTS and not self._make_room(now):
            self.dropped("refused", f"{MAX_TCP_CLIENTS} clients already speak MAVLink: a newcomer closed", "tcp_client_dropped")
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)
        parser = mavutil.mavlink.MAVLink(None)
        parser.robust_parsing = True
        client = _Client(sock, address, now, parser)
        self.clients[sock] = client
        self.selector.register(sock, selectors.EVENT_READ, client)
        self.port = sock  # pymavlink's ``mavtcpin`` API: a client is connected

    def _make_room(self, now: float) -> bool:
        silent = [c for c in self.clients.values() if c.spoke_s is None]
        if not silent:
            silent = [c for c in self.clients.values() if now - c.spoke_s > TCP_CLIENT_EXPIRY_S]
        if not silent:
            return False
        self._drop(min(silent, key=lambda c: c.connected_s), "replaced: the client table was full")
        return True

    def _drop(self, client: _Client, reason: str) -> None:
        self.dropped(reason_key(reason), f"{reason} ({client.address[0]}:{client.address[1]})", "tcp_client_dropped")
        self.selector.unregister(client.sock)
        client.sock.close()
        del self.clients[client.sock]
        if self.current is client:
            self.current = None
        self.port = next(iter(self.clients), None)

    def _expire(self, now: float) -> None:
        for client in [c for c in self.clients.values() if c.spoke_s is None and now - c.connected_s > TCP_HELLO_S]:
            self._drop(client, f"no MAVLink within {TCP_HELLO_S:g} s of connecting")

    # ---- mavfile ----------------------------------------------------------------------------
    def recv(self, n=None) -> bytes:
        """The next whole packets (or bad bytes) of one client, b"" if none has any."""
        now = time.monotonic()
        self._expire(now)
        for key, _ in self.selector.select(0):
            if key.fileobj is self.listen:
                self._accept(now)
                continue
            client = key.data
            if client.sock not in self.clients:
                continue
            try:
                data = client.sock.recv(_READ_BYTES)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                self._drop(client, f"connection error: {exc.strerror or exc}")
                continue
            if not data:
                self._drop(client, "closed by the client")
                continue
            whole = self._whole(client, data)
            if whole:
                self.current = client
                return whole
        return b""

    @staticmethod
    def _whole(client: _Client, data: bytes) -> bytes:
        """The bytes of ``client`` up to the end of its last complete packet (or bad run): its own
        parser says where that is, so the link's parser never holds part of a client's packet."""
        client.pending += data
        client.parser.parse_buffer(data)
        complete = len(client.pending) - client.parser.buf_len()
        whole = bytes(client.pending[:complete])
        del client.pending[:complete]
        return whole

    def post_message(self, msg) -> None:
        if msg.get_type() != "BAD_DATA" and self.current is not None:
            self.current.spoke_s = time.monotonic()
        lean_post_message(self, msg)

    def write(self, buf) -> None:
        """``buf`` to every client; one whose send buffer is full (it does not read) is dropped."""
        for client in list(self.clients.values()):
            try:
                sent = client.sock.send(buf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                self._drop(client, f"connection error: {exc.strerror or exc}")
                continue
            if sent < len(buf):
                self._drop(client, "not reading: its send buffer is full")

    def close(self) -> None:
        for client in list(self.clients.values()):
            client.sock.close()
        self.clients.clear()
        self.selector.close()
        self.listen.close()
