"""Files a daemon writes on the side (the tlog, the log file, the status file), written so that a
full or failing disk never stops the flight.

PX4's logger stops logging on a full SD card and the flight goes on; so does this. A write that
fails (ENOSPC, EDQUOT, EIO, EROFS, ...) is dropped and counted, the file is cut back to the last
whole record (a tlog never holds half a packet), one warning says so, and writing stops; every
:data:`RETRY_S` a record is tried again, and when one goes in, one line says logging resumed and
how many records were lost. Nothing here raises on a write.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

__all__ = ["LogFile", "LogFileHandler", "RETRY_S"]

log = logging.getLogger("ibvs_common.log_file")

RETRY_S = 1.0
"""While writes fail, one record is tried this often (s, monotonic)."""
FLUSH_BYTES = 64 * 1024
FLUSH_S = 0.5
"""Records are gathered and written when this many bytes are waiting or this long (s) has passed,
and on close (one write call, not one per packet)."""


class LogFile:
    """An append-only file of whole records (bytes) that never raises on a write.

    Records are gathered in memory and written together (:data:`FLUSH_BYTES`, :data:`FLUSH_S`,
    :meth:`flush`, :meth:`close`). ``warn(text)`` is told once when writing stops and once when it
    resumes (default: stderr, since the log itself may be the file that failed). ``dropped``
    counts the records lost."""

    def __init__(self, path: str | Path, warn=None, flush_bytes: int = FLUSH_BYTES, flush_s: float = FLUSH_S):
        self.path = str(path)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.warn = warn or (lambda text: log.warning("%s", text))
        self.flush_bytes, self.flush_s = flush_bytes, flush_s
        self.written = 0
        self.dropped = 0
        self.failures = 0
        self._pending = bytearray()
        self._pending_records = 0
        self._flush_at = time.monotonic() + flush_s
        self._retry_at: float | None = None  # paused until then

    @property
    def paused(self) -> bool:
        return self._retry_at is not None

    def write(self, record: bytes) -> None:
        """Queue ``record`` (whole) for the file; written within :data:`FLUSH_S` or dropped."""
        if self.fd < 0:
            return
        if self._retry_at is not None and self._pending_records and time.monotonic() < self._retry_at:
            self.dropped += 1  # paused: keep one record to try again with, drop the rest
            return
        self._pending += record
        self._pending_records += 1
        if len(self._pending) >= self.flush_bytes or time.monotonic() >= self._flush_at:
            self.flush()

    def flush(self) -> bool:
        """Write what is waiting, whole, or drop it; True if the file holds every record so far."""
        self._flush_at = time.monotonic() + self.flush_s
        if not self._pending or self.fd < 0:
            return not self._pending
        if self._retry_at is not None:
            now = time.monotonic()
            if now < self._retry_at:
                return False
            if self._free_bytes() < 4 * self.flush_bytes:
                # still (nearly) full: resuming on the few bytes a failed write gave back would turn
                # the log on and off every second
                self._retry_at = now + RETRY_S
                self.dropped += self._pending_records
                self._pending.clear()
                self._pending_records = 0
                return False
        start = None
        view = memoryview(self._pending)
        try:
            start = os.lseek(self.fd, 0, os.SEEK_END)
            while view:
                view = view[os.write(self.fd, view):]
        except OSError as exc:
            view.release()
            self._failed(exc, start)
            return False
        view.release()
        if self._retry_at is not None:
            self.warn(f"{self.path}: writing again after {self.dropped} records lost")
            self._retry_at = None
        self.written += self._pending_records
        self._pending.clear()
        self._pending_records = 0
        return True

    def _free_bytes(self) -> int:
        try:
            st = os.fstatvfs(self.fd)
        except OSError:
            return 0
        return st.f_bavail * st.f_frsize

    def _failed(self, exc: OSError, start: int | None) -> None:
        self.dropped += self._pending_records
        self.failures += 1
        self._pending.clear()
        self._pending_records = 0
        if start is not None:
            try:
                os.ftruncate(self.fd, start)  # no half record left behind
            except OSError:
                pass
        if self._retry_at is None:
            self.warn(f"{self.path}: write failed ({exc.strerror or exc}): logging paused, the flight goes on; "
                      f"retried every {RETRY_S:g} s")
        self._retry_at = time.monotonic() + RETRY_S

    def close(self) -> None:
        if self.fd >= 0:
            if not self.flush():
                self.dropped += self._pending_records  # paused to the end: what waited is lost too
            self._pending.clear()
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = -1


class LogFileHandler(logging.Handler):
    """A :mod:`logging` handler appending each line to a :class:`LogFile` (a full disk pauses the
    file, never the process, and prints no traceback per line as ``logging.FileHandler`` does)."""

    def __init__(self, path: str | Path):
        super().__init__()
        # each line at once (a log is read while it grows); its own trouble goes to stderr, not to itself
        self.file = LogFile(path, warn=lambda text: print(text, file=sys.stderr, flush=True), flush_s=0.0)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            line = self.format(record) + "\n"
        except Exception:  # a record that cannot be formatted is logging's own problem: say so once
            self.handleError(record)
            return
        self.file.write(line.encode("utf-8", "replace"))

    def close(self) -> None:
        self.file.close()
        super().close()
