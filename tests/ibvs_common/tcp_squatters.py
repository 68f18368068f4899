"""Connections that hold a listening TCP link and never send a byte, for the ``tcpin:`` tests."""

from __future__ import annotations

import socket
import time
from contextlib import contextmanager


@contextmanager
def squatters(port: int, count: int, timeout_s: float = 30.0):
    """``count`` silent TCP connections to ``port`` on loopback, the first made as soon as the
    port listens (a process starting up), the rest without waiting; all closed on exit."""
    held: list[socket.socket] = []
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            held.append(socket.create_connection(("127.0.0.1", port), timeout=1.0))
            break
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing listens on TCP {port} after {timeout_s} s") from None
            time.sleep(0.1)
    try:
        for _ in range(count - 1):
            s = socket.socket()
            s.setblocking(False)
            s.connect_ex(("127.0.0.1", port))
            held.append(s)
        yield held
    finally:
        for s in held:
            s.close()
