"""One process lifecycle for the project's commands: signals only set a flag, SIGHUP is logged
and ignored, and command-line flags fold into a config as one table of overrides.

Used by ``sitl-plant``, ``ibvs-companion`` and ``ibvs-camera``: SIGINT and SIGTERM set
:attr:`StopFlag.requested`, which each main loop checks; teardown is then the loop's
:class:`~contextlib.ExitStack`'s. :func:`flag_overrides` turns ``{"table": {"key": flag value}}``
into the overrides the TOML loaders take (:mod:`ibvs_common.tomlconfig`): a flag that was not
given (None) changes nothing.
"""

from __future__ import annotations

import logging
import signal

from ibvs_common.logs import log_event

__all__ = ["StopFlag", "install_signals", "flag_overrides"]


class StopFlag:
    """Signal handlers only set this flag; the loop checks it."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum=None, frame=None):
        self.requested = True


def install_signals(stop: StopFlag, log: logging.Logger, hangup_reason: str) -> None:
    """SIGINT and SIGTERM set ``stop``; SIGHUP is logged (``hangup_reason``) and ignored."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, stop)
    signal.signal(signal.SIGHUP, lambda signum, frame: log_event(log, "sighup", logging.WARNING, action="ignored",
                                                                 reason=hangup_reason))


def flag_overrides(tables: dict[str, dict]) -> dict[str, dict]:
    """``tables`` without the flags that were not given (None), and without tables left empty."""
    out = {}
    for name, table in tables.items():
        given = {key: value for key, value in table.items() if value is not None}
        if given:
            out[name] = given
    return out
