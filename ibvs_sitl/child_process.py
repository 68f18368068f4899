"""A child process with its log file, ended for sure: SIGTERM, then SIGKILL of its group after a
timeout; on Linux it also gets SIGTERM when the process that started it dies, however it dies
(``PR_SET_PDEATHSIG``), so a killed ``ibvs-sitl`` never leaves a plant or a companion running."""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["ChildFailed", "ChildProcess", "free_port", "stop_all"]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port free on 127.0.0.1 right now, UDP (default) or TCP (``socket.SOCK_STREAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _inherited_env() -> dict[str, str]:
    """This process's environment without ``IBVS_*``: a child's config file is its whole configuration."""
    return {k: v for k, v in os.environ.items() if not k.startswith("IBVS_")}


_KILLED_EXIT_S = 5.0
"""How long a SIGKILLed process group may take to be reaped (a loaded host)."""
_PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _dies_with(parent_pid: int):
    """A ``preexec_fn``: SIGTERM to the child when the thread that started it ends (on Linux, the
    parent's death), and at once if the parent is gone already."""
    def preexec() -> None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGTERM)
    return preexec if _LIBC is not None else None


class ChildFailed(RuntimeError):
    """A child process exited before its work was over."""

    def __init__(self, name: str, code: int | None, tail: str):
        super().__init__(f"{name} exited with code {code} before the run ended; last log lines:\n{tail}")
        self.name, self.code, self.tail = name, code, tail


class ChildProcess:
    """``args`` started in a session of its own, stdout and stderr into ``log_path``; ``cpus``: the
    CPUs it may run on (set as it starts, before its interpreter has started a thread). Start it
    from a thread that lives as long as it should: on Linux it is ended when that thread ends."""

    def __init__(self, name: str, args: list[str], log_path: Path, env: dict[str, str] | None = None, cwd: Path | None = None,
                 cpus: set[int] | None = None):
        self.name, self.args, self.log_path = name, args, Path(log_path)
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, cwd=cwd,
                                      env={**_inherited_env(), **(env or {})}, start_new_session=True,
                                      preexec_fn=_dies_with(os.getpid()))
        if cpus:
            try:
                os.sched_setaffinity(self.popen.pid, cpus)
            except OSError:  # not allowed here (or gone already): it runs where the OS puts it
                pass

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 20) -> str:
        return "\n".join(self.output().splitlines()[-lines:])

    def check(self) -> None:
        """Raise :class:`ChildFailed` if the process has exited."""
        code = self.popen.poll()
        if code is not None:
            raise ChildFailed(self.name, code, self.tail())

    def terminate(self) -> None:
        """SIGTERM, if it still runs (:meth:`stop` then waits for it)."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)

    def stop(self, timeout_s: float = 5.0) -> int:
        """End the process (and anything it started): SIGTERM, then after ``timeout_s`` SIGKILL of
        its process group; returns its exit code."""
        self.terminate()
        try:
            self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(_KILLED_EXIT_S)
        self._log.close()
        return self.popen.returncode


def stop_all(children, timeout_s: float = 5.0) -> None:
    """End several children at once: SIGTERM to each (in the given order), then the same
    ``timeout_s`` for all of them together before SIGKILL, so stopping N costs one grace period."""
    children = list(children)
    for child in children:
        child.terminate()
    deadline = time.monotonic() + timeout_s
    for child in children:
        child.stop(max(0.0, deadline - time.monotonic()))
