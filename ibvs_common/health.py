"""Liveness through a status file: the daemons rewrite it, a container's HEALTHCHECK reads it.

``ibvs-companion --status-file F`` and ``sitl-plant --status-file F`` write
``{"wall_time": unix s, "process": ..., "state": ...}`` about once a second
(atomically: a temporary file renamed over ``F``). ``python -m ibvs_common.health
F --max-age 5`` exits 0 when ``F`` was written within 5 s, 1 otherwise (with
the reason on stderr): a daemon whose loop has stopped turns unhealthy even if
its process lives on.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["StatusFile", "kept_fresh", "main"]


class StatusFile:
    """Writes the status at most every ``period_s`` (wall); no file when ``path`` is empty."""

    def __init__(self, path: str | Path | None, process: str, period_s: float = 1.0):
        self.path = Path(path) if path else None
        self.process, self.period_s = process, period_s
        self._next = 0.0
        self.failures = 0

    def due(self) -> bool:
        """Whether :meth:`update` would write now (a loop checks this before gathering its state)."""
        return self.path is not None and time.monotonic() >= self._next

    def update(self, **state) -> None:
        now = time.monotonic()
        if self.path is None or now < self._next:
            return
        self._next = now + self.period_s
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(json.dumps({"wall_time": time.time(), "process": self.process, **state}))
            os.replace(tmp, self.path)
        except OSError as exc:  # a full disk: the status goes stale (unhealthy), the process flies on
            self.failures += 1
            if self.failures == 1:
                print(f"{self.path}: status not written ({exc.strerror or exc}); retried every {self.period_s:g} s",
                      file=sys.stderr, flush=True)
            return
        if self.failures:
            print(f"{self.path}: status written again after {self.failures} failures", file=sys.stderr, flush=True)
            self.failures = 0


@contextmanager
def kept_fresh(status: StatusFile, **state):
    """Rewrite ``status`` with ``state`` every period from a thread while the block runs (work
    that cannot call :meth:`StatusFile.update` itself, such as writing a run's files, stays healthy)."""
    done = threading.Event()

    def refresh() -> None:
        while True:
            status.update(**state)
            if done.wait(status.period_s):
                return

    thread = threading.Thread(target=refresh, name="status-refresh", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ibvs_common.health", description=__doc__.split("\n\n")[0])
    parser.add_argument("status_file")
    parser.add_argument("--max-age", type=float, default=5.0, help="seconds (default 5)")
    args = parser.parse_args(argv)
    try:
        status = json.loads(Path(args.status_file).read_text())
        age = time.time() - float(status["wall_time"])
    except (OSError, ValueError, KeyError) as exc:
        print(f"unhealthy: no readable status in {args.status_file}: {exc}", file=sys.stderr)
        return 1
    if age > args.max_age:
        print(f"unhealthy: {status.get('process')} status is {age:.1f} s old (max {args.max_age:g} s)", file=sys.stderr)
        return 1
    print(json.dumps(status))
    return 0


if __name__ == "__main__":
    sys.exit(main())
