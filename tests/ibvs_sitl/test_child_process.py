"""ChildProcess and stop_all with real processes: children are ended for sure, several at once in
one grace period (the harness's Ctrl-C path)."""

import signal
import sys
import time

import pytest

from ibvs_sitl.child_process import ChildProcess, stop_all

pytestmark = pytest.mark.process

_STUBBORN = "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
_POLITE = "import sys, time; print('ready', flush=True); time.sleep(60)"


def _started(tmp_path, name: str, code: str) -> ChildProcess:
    child = ChildProcess(name, [sys.executable, "-c", code], tmp_path / f"{name}.log")
    deadline = time.monotonic() + 60
    while "ready" not in child.output():
        assert time.monotonic() < deadline, child.output()
        time.sleep(0.02)
    return child


def test_stop_all_shares_one_grace_period_then_kills_what_ignores_sigterm(tmp_path):
    children = [_started(tmp_path, f"stubborn{i}", _STUBBORN) for i in range(3)]
    polite = _started(tmp_path, "polite", _POLITE)
    started = time.monotonic()
    stop_all([*children, polite], timeout_s=2.0)
    elapsed = time.monotonic() - started
    assert [c.popen.returncode for c in children] == [-signal.SIGKILL] * 3
    assert polite.popen.returncode == -signal.SIGTERM
    assert elapsed < 5.0  # one 2 s grace for all four; one after another would be >= 6 s


def test_stop_is_idempotent_and_returns_the_exit_code(tmp_path):
    child = _started(tmp_path, "polite", _POLITE)
    assert child.stop() == -signal.SIGTERM
    assert child.stop() == -signal.SIGTERM
