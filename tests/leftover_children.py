"""A pytest plugin: a test that leaves a child process running fails (an error at its teardown),
and the child is killed, so that an interrupted or failing test never leaves a plant or a
companion behind on a shared CI host.

What counts, for each test (Linux, ``/proc``): a child of the pytest process that is alive (not
a zombie) after the test's teardown and was not alive when its call began. Children that a
fixture started during setup may outlive the test while the next test is of the same module (a
module-scoped fixture holds them); after the last test of a module, any child started since the
module's first test is a leftover too.

Ctrl-C (``pytest_keyboard_interrupt``, before pytest tears the fixtures down): every child gets
SIGTERM at once and SIGKILL a second later, so no teardown waits on a plant or a companion; and
if the teardown (a Zenoh session waiting on a peer that vanished, a thread's join) still runs
``INTERRUPT_EXIT_S`` after the key, pytest exits there, its children already gone; but not while
something holds the exit (``holding_the_exit``: a compose project being taken down, whose
containers are not children and would be left running).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

_module_start: set[int] = set()
_new_module = True
_call_start: dict[str, set[int]] = {}


INTERRUPT_EXIT_S = 4.0
"""From Ctrl-C to the end of pytest at the latest (a person waits for the prompt)."""

_SESSION_HELPERS = (b"multiprocessing.resource_tracker", b"multiprocessing.forkserver")
"""Children the standard library keeps for the whole session by design."""


def children() -> set[int]:
    """The live (not zombie) children of this process, but the standard library's helpers."""
    pids: set[int] = set()
    try:
        tasks = list(Path(f"/proc/{os.getpid()}/task").iterdir())
    except OSError:
        return pids
    for task in tasks:
        try:
            pids.update(int(p) for p in (task / "children").read_text().split())
        except OSError:
            continue
    return {pid for pid in pids if _alive(pid) and not _helper(pid)}


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _helper(pid: int) -> bool:
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return any(name in command for name in _SESSION_HELPERS)


def _describe(pid: int) -> str:
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return str(pid)
    return f"{pid}: {command[:160]}"


def _kill(pids: set[int]) -> list[str]:
    described = [_describe(pid) for pid in sorted(pids)]
    for pid in pids:
        try:
            os.killpg(pid, signal.SIGKILL) if os.getpgid(pid) == pid else os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    return described


def _module_of(item) -> str | None:
    return None if item is None else str(item.path)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    global _module_start, _new_module
    if _new_module:
        _module_start, _new_module = children(), False
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    _call_start[item.nodeid] = children()
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    global _new_module
    result = yield
    started = _call_start.pop(item.nodeid, None)
    now = children()
    left = now - started if started is not None else set()
    if _module_of(nextitem) != _module_of(item):  # the module's fixtures are gone too
        left |= now - _module_start
        _new_module = True
    if left:
        pytest.fail("left child processes running (killed now):\n" + "\n".join(_kill(left)), pytrace=False)
    return result


def pytest_keyboard_interrupt(excinfo):
    pressed = time.monotonic()
    threading.Thread(target=_exit_after, args=(pressed + INTERRUPT_EXIT_S,), name="interrupt-deadline", daemon=True).start()
    pids = children()
    for pid in pids:
        try:
            os.killpg(pid, signal.SIGTERM) if os.getpgid(pid) == pid else os.kill(pid, signal.SIGTERM)
        except OSError:
            pass
    while pids and time.monotonic() < pressed + 1.0:
        time.sleep(0.02)
        pids = {pid for pid in pids if _alive(pid)}
    if pids:
        _kill(pids)


_holds: set[str] = set()


@contextmanager
def holding_the_exit(what: str):
    """While the block runs (and its teardown after a Ctrl-C), the interrupt deadline waits."""
    _holds.add(what)
    try:
        yield
    finally:
        _holds.discard(what)


def _exit_after(deadline: float) -> None:
    time.sleep(max(0.0, deadline - time.monotonic()))
    while _holds:
        time.sleep(0.1)
    _kill(children())
    print(f"\ninterrupted: teardown still running {INTERRUPT_EXIT_S:g} s after Ctrl-C; exiting now (no child left)",
          file=sys.__stderr__, flush=True)
    os._exit(2)
