"""A two-process SITL run for tests: sitl-plant + ibvs-companion, observed over Zenoh and MAVLink.

The observer records ``<ns>/truth/pose`` (50 Hz, sim time) from its own Zenoh
session and can talk to the plant on a second MAVLink link (a GCS).
"""

from __future__ import annotations

import math
import sys
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

import numpy as np

from ibvs_common.zenoh_session import open_session
from ibvs_sitl.orchestrator import Observer
from tests.processes import ROOT, Process, free_port, free_tcp_port, gcs_link

SITL_PLANT = ROOT / "configs" / "sitl" / "plant.toml"
SITL_COMPANION = ROOT / "configs" / "sitl" / "companion.toml"
CASE1 = ROOT / "configs" / "cases" / "case1.toml"


def truth_arrays(obs: Observer):
    """Time (s), position (m, world z-up) and quaternion (FLU -> world) of the truth samples."""
    with obs.lock:
        rows = list(obs.truth)
    t = np.array([r["time_us"] for r in rows]) * 1e-6
    return t, np.array([r["position_enu_m"] for r in rows]), np.array([r["quat_enu_flu"] for r in rows])


def yaw(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class SitlRun:
    plant: Process
    companion: Process | None
    truth: Observer
    mavlink_port: int
    observer_port: int
    zenoh_port: int
    plant_args: list

    def wait_sim_time(self, t_s: float, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.truth.latest_time_s() < t_s:
            if time.monotonic() > deadline:
                raise AssertionError(f"sim time {self.truth.latest_time_s():.2f} s < {t_s} s after {timeout_s} s\n"
                                     f"--- plant ---\n{self.plant.output()[-3000:]}\n--- companion ---\n"
                                     f"{self.companion.output()[-3000:] if self.companion else ''}")
            for proc in (self.plant, self.companion):
                if proc is not None and proc.popen.poll() is not None and self.truth.latest_time_s() < t_s:
                    raise AssertionError(f"{proc.args[2]} exited with {proc.popen.returncode}\n{proc.output()[-3000:]}")
            time.sleep(0.05)

    def observer(self):
        return gcs_link(self.observer_port, system=254)

    def release_time(self) -> float:
        """When the plant released the vehicle (sim s), as it reports it."""
        released = self.truth.release_time_s()
        assert released is not None, "never armed in OFFBOARD"
        return released


def plant_command(mavlink_port, observer_port, zenoh_port, case=CASE1, *extra):
    return [sys.executable, "-m", "sitl_plant.server", "--config", str(SITL_PLANT), "--case", str(case),
            "--mavlink", f"udpin:127.0.0.1:{mavlink_port}", "--mavlink", f"udpin:127.0.0.1:{observer_port}",
            "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", *extra]


def companion_command(mavlink_port, zenoh_port, *extra):
    return [sys.executable, "-m", "companion.daemon", "--config", str(SITL_COMPANION),
            "--mavlink", f"udpout:127.0.0.1:{mavlink_port}", "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}", *extra]


@contextmanager
def sitl(case=CASE1, plant_extra=(), companion_extra=(), start_companion=True):
    """Start plant (+ companion) and a truth observer; everything is ended on exit."""
    mavlink_port, observer_port, zenoh_port = free_port(), free_port(), free_tcp_port()
    truth = Observer()
    args = plant_command(mavlink_port, observer_port, zenoh_port, case, *plant_extra)
    with ExitStack() as stack:
        plant = Process(args)
        stack.callback(plant.stop)
        session = stack.enter_context(open_session("peer", connect=[f"tcp/127.0.0.1:{zenoh_port}"]))
        session.declare_subscriber("ibvs/truth/pose", truth.subscriber(truth.truth))
        deadline = time.monotonic() + 60.0
        while truth.latest_time_s() < 0:  # the observer sees the plant before anything moves
            assert plant.popen.poll() is None and time.monotonic() < deadline, plant.output()
            time.sleep(0.02)
        companion = None
        if start_companion:
            companion = Process(companion_command(mavlink_port, zenoh_port, *companion_extra))
            stack.callback(companion.stop)
        yield SitlRun(plant, companion, truth, mavlink_port, observer_port, zenoh_port, args)


def errors_after_release(run: SitlRun, goal=(0.0, 0.0, 0.5), goal_yaw=0.0):
    """(t since release, position error m, yaw error rad, positions) of the truth record."""
    t, p, q = truth_arrays(run.truth)
    t0 = run.release_time()
    keep = t >= t0 - 1e-9
    err = np.linalg.norm(p[keep] - np.array(goal), axis=1)
    yaw_err = (yaw(q[keep]) - goal_yaw + math.pi) % (2 * math.pi) - math.pi
    return t[keep] - t0, err, yaw_err, p[keep]
