"""Logs of both processes: ``key=value`` (logfmt) lines on stderr, and "count it, log it once".

``log_event(logger, "state", to="ACTIVE", why="armed")`` writes
``ts=2026-12-13T02:49:09.123 level=INFO logger=NAME event=state to=ACTIVE why=armed``;
any other message goes out as ``msg="..."``; values with spaces, quotes or ``=``
are quoted, so logfmt parsers read every line of both daemons. Under systemd
(``JOURNAL_STREAM`` set) each line starts with its syslog priority (``<6>``
info, ``<4>`` warning, ...), which journald reads as the entry's priority.
:class:`OnceLog` counts every bad input by key and logs the first of each key
only: a flood of garbage cannot flood the log.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections import Counter

from ibvs_common.log_file import LogFileHandler

__all__ = ["logfmt_value", "log_event", "reason_key", "OnceLog", "LogfmtFormatter", "configure_logging", "LOG_LEVELS",
           "add_verbosity_flags", "level_of"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
_SYSLOG_PRIORITY = {"DEBUG": 7, "INFO": 6, "WARNING": 4, "ERROR": 3, "CRITICAL": 2}


def logfmt_value(value) -> str:
    """``value`` as one logfmt token (quoted with escapes when it needs to be)."""
    text = str(value)
    if text and not any(c in text for c in ' "=\\\n\t'):
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def log_event(logger: logging.Logger, event: str, level: int = logging.INFO, **fields) -> None:
    """One greppable line: ``event=NAME key=value ...``."""
    parts = [f"event={event}"] + [f"{k}={logfmt_value(v)}" for k, v in fields.items()]
    logger.log(level, " ".join(parts))


def reason_key(reason: str, prefix: str = "") -> str:
    """The counting key of a reason: its text before any ``:``, spaces as ``_`` (``"bad CRC: ..."`` -> ``bad_CRC``)."""
    return prefix + reason.split(":")[0].strip().replace(" ", "_")[:40]


class OnceLog:
    """Counts problems by key; logs the first of each key (WARNING) with its reason."""

    def __init__(self, logger: logging.Logger):
        self.logger = logger
        self.counts: Counter = Counter()

    def __call__(self, key: str, reason: str, event: str | None = None) -> None:
        """Count ``key``; the first time, log ``event=KEY`` (or ``event=EVENT what=KEY``) with ``reason``."""
        self.counts[key] += 1
        if self.counts[key] == 1:
            fields = {"what": key} if event else {}
            log_event(self.logger, event or key, logging.WARNING, **fields, reason=reason, note="counted, logged once")

    def total(self) -> int:
        return sum(self.counts.values())


class LogfmtFormatter(logging.Formatter):
    """``ts=... level=... logger=...`` then the message: as is when it is ``event=...`` key=value
    pairs, else as ``msg="..."``; an exception as ``exc="..."``. ``journald``: ``<priority>`` first."""

    def __init__(self, journald: bool = False):
        super().__init__(datefmt="%Y-%m-%dT%H:%M:%S")
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        message = record.getMessage()
        body = message if message.startswith("event=") else f"msg={logfmt_value(message)}"
        line = (f"ts={self.formatTime(record, self.datefmt)}.{int(record.msecs):03d} level={record.levelname} "
                f"logger={record.name} {body}")
        if record.exc_info:
            line += f" exc={logfmt_value(self.formatException(record.exc_info))}"
        if self.journald:
            line = f"<{_SYSLOG_PRIORITY.get(record.levelname, 6)}>{line}"
        return line


def configure_logging(level_name: str, log_file: str | None = None) -> None:
    """logfmt lines on stderr (and appended to ``log_file`` if given) at ``level_name`` (one of
    :data:`LOG_LEVELS`, any case)."""
    level = level_name.upper()
    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {level_name!r}")
    stderr = logging.StreamHandler(sys.stderr)
    stderr.setFormatter(LogfmtFormatter(journald=bool(os.environ.get("JOURNAL_STREAM"))))
    handlers: list[logging.Handler] = [stderr]
    if log_file:
        handlers.append(LogFileHandler(log_file))
        handlers[-1].setFormatter(LogfmtFormatter())
    logging.basicConfig(level=level, handlers=handlers, force=True)


def add_verbosity_flags(parser: argparse.ArgumentParser) -> None:
    """``--log-level LEVEL``, ``-v`` (DEBUG) and ``-q`` (WARNING only) on ``parser``."""
    parser.add_argument("--log-level", default="INFO", type=str.upper, choices=LOG_LEVELS)
    loud = parser.add_mutually_exclusive_group()
    loud.add_argument("-v", "--verbose", action="store_true", help="log DEBUG lines too (same as --log-level DEBUG)")
    loud.add_argument("-q", "--quiet", action="store_true", help="log warnings and errors only (same as --log-level WARNING)")


def level_of(args: argparse.Namespace) -> str:
    """The log level the flags of :func:`add_verbosity_flags` ask for."""
    return "DEBUG" if args.verbose else "WARNING" if args.quiet else args.log_level
