"""A real Ray cluster for tests: a head and workers started by ``ray start --block`` as separate
processes (each in its own process group, so that stopping one ends its raylet and its workers).

Every node gets free ports, 1 CPU, a small object store and the cluster's own token
(``RAY_AUTH_TOKEN``, which Ray asks for by default); the session's files go to a short temporary
folder (Ray's socket paths must stay under 108 bytes). Ray binds its GCS and raylets on every
interface whatever ``--node-ip-address`` says: the token is what keeps others out.
"""

from __future__ import annotations

import os
import secrets
import signal
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from tests.processes import Process, free_tcp_port

__all__ = ["RayCluster", "ray_cluster"]

RAY = str(Path(sys.executable).parent / "ray")
_START_TIMEOUT_S = 120.0
"""A node's start on a busy 2-core host (5-10 s idle)."""


def _node_ports(cpus: int = 1) -> list[str]:
    args = []
    for flag in ("--node-manager-port", "--object-manager-port", "--dashboard-agent-listen-port", "--dashboard-agent-grpc-port",
                 "--runtime-env-agent-port", "--metrics-export-port"):
        args += [flag, str(free_tcp_port())]
    return args + ["--num-cpus", str(cpus), "--object-store-memory", str(100 * 1024 * 1024), "--node-ip-address", "127.0.0.1",
                   "--disable-usage-stats"]


class RayCluster:
    """The head's address (``127.0.0.1:PORT``, its GCS) and Ray Client address
    (``ray://127.0.0.1:PORT``), the environment a driver needs (the token), and
    :meth:`add_worker` / :meth:`kill` of nodes."""

    def __init__(self, temp_dir: str, head_cpus: int = 1):
        self.temp_dir = temp_dir
        self.env = {"RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
        self.port = free_tcp_port()
        self.address = f"127.0.0.1:{self.port}"
        self.client_port = free_tcp_port()
        self.client_address = f"ray://127.0.0.1:{self.client_port}"
        self.nodes: list[Process] = []
        self.cpus = head_cpus
        self._start(["--head", "--port", str(self.port), "--ray-client-server-port", str(self.client_port),
                     "--include-dashboard", "false", "--dashboard-port", str(free_tcp_port()), "--temp-dir", temp_dir],
                    head_cpus)

    def _start(self, args: list[str], cpus: int = 1) -> Process:
        node = Process([RAY, "start", "--block", *args, *_node_ports(cpus)], env=self.env)
        self.nodes.append(node)
        deadline = time.monotonic() + _START_TIMEOUT_S
        while "Ray runtime started" not in node.output():
            if node.popen.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray start {' '.join(args[:2])} did not start: {node.output()[-2000:]}")
            time.sleep(0.2)
        return node

    def add_worker(self) -> Process:
        """One more node of 1 CPU; returns once the cluster counts its CPU."""
        node = self._start(["--address", self.address])
        self.cpus += 1
        self.wait_for_cpus(self.cpus)
        return node

    def wait_for_cpus(self, cpus: int) -> None:
        deadline = time.monotonic() + _START_TIMEOUT_S
        while True:
            status = subprocess.run([RAY, "status", "--address", self.address], env={**os.environ, **self.env},
                                    capture_output=True, text=True, timeout=60).stdout
            if f"/{cpus:.1f} CPU" in status:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"the cluster never counted {cpus} CPUs: {status[-1500:]}")
            time.sleep(0.5)

    def running(self, node: Process, task: str) -> bool:
        """Whether ``node`` runs a task of the function ``task`` now (Ray titles the worker
        process ``ray::<function>`` while it runs one, ``ray::IDLE`` between tasks)."""
        for pid in _descendants(node.popen.pid):
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0", 1)[0]
            except OSError:
                continue
            if title == f"ray::{task}".encode():
                return True
        return False

    def wait_for_a_start(self, node: Process, task: str, timeout_s: float) -> None:
        """Returns as a task of the function ``task`` starts on ``node``: seen running where the
        poll before saw none (a flight seen under way may be about to end). Ray gives the next
        task to a worker ~3 ms after the last ends, a gap the 20 ms polls mostly miss: the start
        seen is the node's first, or one after it idled."""
        deadline = time.monotonic() + timeout_s
        was_running = True
        while True:
            running = self.running(node, task)
            if running and not was_running:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"no {task} task started on the node in {timeout_s:.0f} s")
            was_running = running
            time.sleep(0.02)

    def kill(self, node: Process) -> None:
        """SIGKILL of a worker node and all it started, its running flights among them: a node
        lost, as a crashed host."""
        _kill_group(node)
        node.stop(timeout_s=5.0)
        self.cpus -= 1

    def stop(self) -> None:
        """Every node ended, with all it started (``ray start`` leaves its raylet to a SIGTERM)."""
        for node in reversed(self.nodes):
            victims = _descendants(node.popen.pid)
            node.stop(timeout_s=5.0)
            for pid in victims:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


def _descendants(pid: int) -> list[int]:
    """Every process under ``pid`` (Ray's task workers run in process groups of their own)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        children = parents.get(todo.pop(), [])
        out += children
        todo += children
    return out


def _kill_group(node: Process) -> None:
    """SIGKILL of the node's process group and of every process under it."""
    victims = _descendants(node.popen.pid)
    try:
        os.killpg(node.popen.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    for pid in victims:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@contextmanager
def ray_cluster(head_cpus: int = 1, temp_dir: str | None = None):
    """A head of ``head_cpus`` CPUs (add workers with :meth:`RayCluster.add_worker`), ended with
    every node; ``temp_dir``: Ray's session folder (default: a new one, removed at the end; Ray's
    own /tmp/ray is where ``--cluster auto`` looks)."""
    folder = temp_dir or tempfile.mkdtemp(prefix="ray", dir="/tmp")
    cluster = None
    try:
        cluster = RayCluster(folder, head_cpus)
        yield cluster
    finally:
        if cluster is not None:
            cluster.stop()
        if temp_dir is None:
            shutil.rmtree(folder, ignore_errors=True)
