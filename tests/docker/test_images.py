"""The two images of docker/Dockerfile on a real Docker engine: the slim companion image holds
the daemon and the camera tool and nothing of the harness, within its size; the arm64 build of it
runs the daemon (through qemu-user-static) and flies Case 1 against the x86-64 plant.

The arm64 image takes ~20 min to build here from nothing (its Debian base is debootstrapped
under emulation), so the suite does not build it: ``docker/build.sh --platform linux/arm64``
does, and then the arm64 tests run (``IBVS_TEST_ARM64=1`` builds it first). Skipped, with the
reason, where no Docker engine answers.
"""

import json
import os
import subprocess

import pytest

from tests.conftest import ROOT
from tests.docker.conftest import engine_missing

pytestmark = [pytest.mark.process, pytest.mark.docker]

SLIM_MAX_BYTES = 350e6
ARM64 = "ibvs-companion:arm64"


def _run(image: str, *args: str, entrypoint: str | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    extra = ["--entrypoint", entrypoint] if entrypoint else []
    return subprocess.run(["docker", "run", "--rm", *extra, image, *args], capture_output=True, text=True, timeout=timeout)


def _inspect(image: str, template: str) -> str:
    return subprocess.run(["docker", "image", "inspect", "-f", template, image], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_the_companion_image_is_slim_and_holds_the_daemon_and_the_camera_tool_only(images):
    image = images["companion"]
    size = int(_inspect(image, "{{.Size}}"))
    assert size <= SLIM_MAX_BYTES, f"{image} is {size / 1e6:.0f} MB"
    assert _run(image, "ibvs-companion", "--version").stdout.startswith("ibvs-companion ")
    assert _run(image, "ibvs-camera", "--help").returncode == 0
    # every module of the companion's side imports (ROS 2 message types too); the harness's do not
    probe = ("import pkgutil, importlib, companion, ibvs_common, ibvs_common.ros2_wire as w\n"
             "for pkg in (companion, ibvs_common):\n"
             "    for m in pkgutil.iter_modules(pkg.__path__): importlib.import_module(pkg.__name__ + '.' + m.name)\n"
             "w.typestore()\n"
             "gone = []\n"
             "for name in ('matplotlib', 'tqdm', 'ibvs_sitl', 'sitl_plant', 'pip'):\n"
             "    try: importlib.import_module(name)\n"
             "    except ImportError: gone.append(name)\n"
             "import os; print(gone, os.getuid())")
    proc = _run(image, "python3", "-c", probe)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["['matplotlib',", "'tqdm',", "'ibvs_sitl',", "'sitl_plant',", "'pip']", "1000"]
    assert _run(image, "-c", "true", entrypoint="sh").returncode != 0  # no shell: a runtime, not a system
    print(f"{image}: {size / 1e6:.0f} MB; {images['sitl']}: {int(_inspect(images['sitl'], '{{.Size}}')) / 1e6:.0f} MB")


@pytest.fixture(scope="module")
def arm64_image():
    reason = engine_missing()
    if reason:
        pytest.skip(reason)
    if os.environ.get("IBVS_TEST_ARM64") == "1":
        proc = subprocess.run(["bash", str(ROOT / "docker" / "build.sh"), "--platform", "linux/arm64"],
                              capture_output=True, text=True, timeout=5400)
        assert proc.returncode == 0, proc.stderr[-3000:]
    elif subprocess.run(["docker", "image", "inspect", ARM64], capture_output=True).returncode != 0:
        pytest.skip(f"no {ARM64} image: build it with docker/build.sh --platform linux/arm64 (~20 min here, "
                    "under qemu-user-static), or set IBVS_TEST_ARM64=1 to have this test build it")
    return ARM64


def test_the_arm64_companion_image_runs_the_daemon_on_an_arm64_interpreter(arm64_image):
    assert _inspect(arm64_image, "{{.Os}}/{{.Architecture}}") == "linux/arm64"
    assert int(_inspect(arm64_image, "{{.Size}}")) <= SLIM_MAX_BYTES
    proc = _run(arm64_image, "python3", "-c", "import platform, cv2, zenoh, numpy, pymavlink.mavutil; print(platform.machine())")
    assert proc.stdout.strip() == "aarch64", proc.stderr[-2000:]
    assert _run(arm64_image, "ibvs-companion", "--version").stdout.startswith("ibvs-companion ")


def test_the_arm64_companion_flies_case1_against_the_x86_64_plant_across_containers(arm64_image, project):
    # lockstep: the emulated companion (~0.3x real time here) sets the pace, the flight is the same
    p = project(COMPANION_IMAGE=arm64_image, DURATION=10)
    proc = p.compose("up", "--abort-on-container-exit", "--exit-code-from", "recorder", timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    summary = json.loads((p.folder / "summary.json").read_text())
    assert summary["failsafe_events"] == [] and summary["frames_used"] >= 250, summary
    assert summary["final_position_error_m"] < 0.6, summary  # from 5.05 m: closing in, 10 s into a ~12 s convergence
    companion_log = (p.folder / "companion.log").read_text()
    assert "to=ACTIVE" in companion_log and "event=stop exit_code=0" in companion_log
