"""Logs of both processes: ``key=value`` (logfmt) lines on stderr, and "count it, log it once".

``log_event(logger, "state", to="ACTIVE", why="armed")`` writes
``ts=2026-12-13T02:49:09.123 level=INFO logger=NAME event=state to=ACTIVE why=armed``;
values with spaces, quotes or ``=`` are quoted, so logfmt parsers read every
line. :class:`OnceLog` counts every bad input by key and logs the first of
each key only: a flood of garbage cannot flood the log.
"""

from __future__ import annotations

import logging
import sys
from collections import Counter

__all__ = ["logfmt_value", "log_event", "reason_key", "OnceLog", "configure_logging", "LOG_LEVELS"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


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


def configure_logging(level_name: str, log_file: str | None = None) -> None:
    """logfmt lines on stderr (and appended to ``log_file`` if given) at ``level_name`` (one of
    :data:`LOG_LEVELS`, any case)."""
    level = level_name.upper()
    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {level_name!r}")
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_file:
        handlers.append(logging.FileHandler(log_file))
    logging.basicConfig(level=level, handlers=handlers, force=True,
                        format="ts=%(asctime)s.%(msecs)03d level=%(levelname)s logger=%(name)s %(message)s",
                        datefmt="%Y-%m-%dT%H:%M:%S")
