"""``ibvs-sitl run --flight-stack px4 --px4-build DIR``: a real PX4 SITL build as the flight
controller, between the plant (its external simulator) and the companion.

Three processes:

* ``sitl-plant --physics-backend px4-hil`` (:mod:`sitl_plant.px4_hil_backend`): physics, sensors
  and camera, on TCP ``4560 + i``. In lockstep (the default) it also relays PX4's onboard link to
  the companion and gives the companion its IMU and attitude, so all three advance together;
  with ``--realtime`` it paces PX4 at the wall clock and the companion talks to PX4 directly;
* PX4 (``DIR/bin/px4 -i i``) with the airframe ``configs/px4/22100_ibvs_plus``, copied into a
  copy of ``DIR/etc`` in the run folder (the build is not touched): EKF2, commander, OFFBOARD,
  the rate controller and the control allocation;
* ``ibvs-companion`` on PX4's onboard link (PX4 sends it to UDP ``14540 + i``), through the
  plant's relay in lockstep.

``i`` is the first PX4 instance whose ports are free here. PX4 binds its UDP ports (14580,
18570, 14280, 13030, each ``+ i``) on every interface, so the whole run (the three processes and
the observer) goes into a private network namespace of its own, with only a loopback, when
``unshare`` can make one (:func:`private_network_command`; ``--host-network`` keeps the host's).
Not run in CI (no PX4 build there): by hand, see docs/px4.md.
"""

from __future__ import annotations

import dataclasses as dc
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

from companion.config import CompanionConfig
from ibvs_sitl.shipped import configs_dir

__all__ = ["PX4_AIRFRAME", "PX4_MODEL", "PRIVATE_NETWORK_ENV", "px4_binary", "free_px4_instance", "simulator_port",
           "companion_for_px4", "onboard_port", "px4_command", "private_network_command", "PX4_RATE_GAIN_NM_S"]

PX4_AIRFRAME = configs_dir() / "px4" / "22100_ibvs_plus"
PX4_MODEL = "ibvs_plus"
_UDP_PORTS = (14540, 14580, 18570, 14280, 14030, 13030, 13280)
_SIMULATOR_PORT = 4560
PX4_RATE_GAIN_NM_S = (0.6, 0.6, 1.0)
"""The companion's torque-to-rate gain for PX4 with the shipped airframe (docs/px4.md). PX4's own
loop applies only 0.106 / 0.106 / 0.300 N m s/rad, too weak to fly eq. 56's damping (gamma = 1.5)
the way the plant's emulated loop does: with ``rate_gain_nm_s = gamma`` PX4 applied 7 % of the
law's torque and the level mode lost its landmarks 1.5 s after the release; with this gain both
modes converge (measured with real PX4 at 250 Hz setpoints, 2026-12-13)."""
PRIVATE_NETWORK_ENV = "IBVS_SITL_PRIVATE_NETWORK"
"""Set inside the private network namespace (so a run re-executed there does not do it again)."""


def px4_binary(build: Path) -> Path | None:
    """``build/bin/px4`` if ``build`` looks like a PX4 SITL build folder (it also has ``etc``)."""
    binary = Path(build) / "bin" / "px4"
    return binary if binary.is_file() and (Path(build) / "etc" / "init.d-posix").is_dir() else None


def _free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_px4_instance(limit: int = 10) -> int:
    """The first PX4 instance (0 ..) whose simulator and MAVLink ports are all free."""
    for i in range(limit):
        if _free(_SIMULATOR_PORT + i, socket.SOCK_STREAM) and all(_free(p + i, socket.SOCK_DGRAM) for p in _UDP_PORTS):
            return i
    raise OSError(f"no free PX4 instance among 0-{limit - 1}: their ports are taken")


def simulator_port(instance: int) -> int:
    """The TCP port PX4 instance ``instance`` connects to its simulator on."""
    return _SIMULATOR_PORT + instance


def onboard_port(instance: int) -> int:
    """The UDP port PX4 instance ``instance`` sends its onboard link (the companion's) to."""
    return 14540 + instance


def companion_for_px4(companion: CompanionConfig, instance: int, relay_port: int | None = None) -> CompanionConfig:
    """``companion`` (the case's target and gains) with the torque-to-rate gain measured for PX4
    (:data:`PX4_RATE_GAIN_NM_S`): with ``relay_port``, in the lockstep, on the plant's relay of
    PX4's onboard link (it listens on UDP ``relay_port``); without, on PX4's onboard link itself,
    paced by the wall clock."""
    url = f"udpin:127.0.0.1:{relay_port if relay_port is not None else onboard_port(instance)}"
    return dc.replace(companion, mavlink=dc.replace(companion.mavlink, url=url, autopilot="px4"),
                      clock=dc.replace(companion.clock, lockstep=relay_port is not None),
                      output=dc.replace(companion.output, rate_gain_nm_s=PX4_RATE_GAIN_NM_S))


def px4_command(build: Path, folder: Path, instance: int) -> tuple[list[str], dict[str, str], Path]:
    """(command line, environment, working folder) of PX4 for a run in ``folder``: PX4's ``etc``
    copied there with the airframe added."""
    work = folder.resolve() / "px4"
    etc = work / "etc"
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(Path(build) / "etc", etc, symlinks=True)
    shutil.copy(PX4_AIRFRAME, etc / "init.d-posix" / "airframes" / PX4_AIRFRAME.name)
    (work / "instance").mkdir()
    binary = px4_binary(build)
    return [str(binary.resolve()), "-i", str(instance), "-d", str(etc)], {"PX4_SIM_MODEL": PX4_MODEL}, work / "instance"


def private_network_command(argv: list[str]) -> list[str] | None:
    """The command that runs ``ibvs-sitl`` with ``argv`` again inside a new network namespace with
    its loopback up (``unshare -n``, ``-rn`` when not root), or None when this machine cannot make
    one (no ``unshare`` or ``ip``, no permission) or this process already runs in one."""
    if os.environ.get(PRIVATE_NETWORK_ENV) or not (shutil.which("unshare") and shutil.which("ip")):
        return None
    flags = ["-n"] if os.geteuid() == 0 else ["-r", "-n"]
    probe = subprocess.run(["unshare", *flags, "ip", "link", "set", "lo", "up"], capture_output=True, timeout=10)
    if probe.returncode != 0:
        return None
    return ["unshare", *flags, "sh", "-c", 'ip link set lo up && exec "$@"', "sh", sys.executable, "-m", "ibvs_sitl.cli", *argv]
