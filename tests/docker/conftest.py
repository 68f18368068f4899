"""Docker fixtures: the images (docker/build.sh, once a session) and compose projects that are
always taken down. Skipped, with the reason, where no Docker engine answers."""

import json
import os
import subprocess
import sys
import threading
import time
import uuid
from contextlib import contextmanager

import pytest

from tests.conftest import ROOT
from tests.leftover_children import holding_the_exit

COMPOSE = ROOT / "docker" / "compose.yaml"


def engine_missing() -> str | None:
    """Why no Docker engine can be used here, or None."""
    try:
        proc = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"no docker client: {exc}"
    return None if proc.returncode == 0 else f"no Docker engine answers: {proc.stderr.strip()[:200]}"


@pytest.fixture(scope="session")
def images() -> dict[str, str]:
    """The images of docker/Dockerfile, built by docker/build.sh --cluster: {"companion": tag, "sitl":
    tag, "cluster": tag}."""
    reason = engine_missing()
    if reason:
        pytest.skip(reason)
    proc = subprocess.run(["bash", str(ROOT / "docker" / "build.sh"), "--cluster"], capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    print("\n".join(line for line in proc.stderr.splitlines() if not line.startswith("build.sh:   ")))
    return {"companion": "ibvs-companion:local", "sitl": "ibvs-sitl:local", "cluster": "ibvs-cluster:local"}


@contextmanager
def busy_cores(n: int = os.cpu_count() or 1):
    """``n`` processes spinning on the CPU (a loaded CI host) while the block runs; ended after."""
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in spinners:
            p.kill()
            p.wait()


class Project:
    """One compose project: its name, run folder and commands; ``down`` removes all of it."""

    def __init__(self, tmp_path, case="case1", **env):
        self.name = f"ibvstest{uuid.uuid4().hex[:8]}"
        self.runs = tmp_path / "runs"
        self.folder = self.runs / f"{case}-compose"
        self.env = {**os.environ, "RUNS_DIR": str(self.runs), "CASE": case, **{k: str(v) for k, v in env.items()}}

    def compose(self, *args, timeout=600):
        return subprocess.run(["docker-compose", "-p", self.name, "-f", str(COMPOSE), *args], env=self.env,
                              capture_output=True, text=True, timeout=timeout)

    def container(self, service: str) -> str:
        return f"{self.name}_{service}_1"

    @contextmanager
    def health_watched(self, service: str, every_s: float = 1.0):
        """Yields a list that a thread fills with the service's health while its container runs
        (``docker inspect``: "starting", "healthy", "unhealthy"), until the block ends."""
        seen: list[str] = []
        done = threading.Event()

        def watch() -> None:
            while not done.wait(every_s):
                proc = subprocess.run(["docker", "inspect", "-f", "{{.State.Running}} {{.State.Health.Status}}",
                                       self.container(service)], capture_output=True, text=True, timeout=30)
                running, _, status = proc.stdout.strip().partition(" ")
                if proc.returncode == 0 and running == "true":
                    seen.append(status)

        thread = threading.Thread(target=watch, daemon=True)
        thread.start()
        try:
            yield seen
        finally:
            done.set()
            thread.join()

    def recorder_status(self) -> dict:
        proc = subprocess.run(["docker", "exec", self.container("recorder"), "cat", "/tmp/status.json"],
                              capture_output=True, text=True, timeout=20)
        return json.loads(proc.stdout) if proc.returncode == 0 and proc.stdout else {}

    def wait_released(self, after_s: float, timeout_s: float = 180.0) -> float:
        """Wait until the run is ``after_s`` sim seconds past the release; returns that sim time."""
        deadline = time.monotonic() + timeout_s
        release = None
        while time.monotonic() < deadline:
            status = self.recorder_status()
            if status.get("state") == "released":
                release = release if release is not None else status["sim_time_s"]
                if status["sim_time_s"] >= release + after_s:
                    return status["sim_time_s"]
            time.sleep(0.5)
        raise AssertionError(f"not {after_s} s past the release within {timeout_s} s\n" + self.compose("logs", "--tail", "30").stdout)

    def left_behind(self) -> list[str]:
        label = f"label=com.docker.compose.project={self.name}"
        found = []
        for kind in (["ps", "-a"], ["network", "ls"], ["volume", "ls"]):
            out = subprocess.run(["docker", *kind, "-q", "--filter", label], capture_output=True, text=True).stdout.split()
            found += [f"{kind[0]} {x}" for x in out]
        return found

    def down(self):
        proc = self.compose("down", "-v", "--remove-orphans", timeout=120)
        assert proc.returncode == 0, proc.stderr


@pytest.fixture
def project(images, tmp_path):
    projects = []

    def make(**kwargs):
        projects.append(Project(tmp_path, **kwargs))
        return projects[-1]

    with holding_the_exit("compose projects"):  # Ctrl-C: pytest waits for their down
        yield make
        for p in projects:
            p.down()
            assert p.left_behind() == []


