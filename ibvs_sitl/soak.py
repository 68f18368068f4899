"""``ibvs-sitl soak``: both processes flying for minutes, their resources sampled every 10 s.

The plant and the companion run as in ``ibvs-sitl run`` but on the real-time clock (as on a
vehicle), hovering at the case's goal for ``minutes``; optionally a hostile peer sends junk
datagrams to the plant's MAVLink port the whole time (``junk_hz``). Every ``every_s`` of wall time
a line gives, per process, the resident memory (MB), open file descriptors, threads and CPU (% of
one core since the last line, from ``/proc``), and the position error from the plant's truth.
The result: ``soak.json``, ``soak.png`` (memory and error over time) in the folder, and a verdict:
each process's memory after the first minute stays within ``+-rss_band_mb`` of its value then.
"""

from __future__ import annotations

import dataclasses as dc
import json
import os
import socket
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from ibvs_common import topics
from ibvs_common.zenoh_session import open_session
from ibvs_sitl.case import load_case
from ibvs_sitl.child_process import ChildFailed, ChildProcess, free_port, stop_all
from ibvs_sitl.orchestrator import write_configs
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.shipped import SITL_COMPANION, SITL_PLANT

__all__ = ["ProcessSample", "sample_process", "soak", "flat"]

_PAGE = os.sysconf("SC_PAGE_SIZE")
_TICKS = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class ProcessSample:
    """One look at a process in ``/proc``: resident memory (MB), fds, threads, CPU time (s)."""

    rss_mb: float
    fds: int
    threads: int
    cpu_s: float


def sample_process(pid: int) -> ProcessSample:
    """Read ``/proc/PID``: statm (resident pages), fd/ (descriptors), stat (threads, utime+stime)."""
    resident = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / _TICKS  # utime, stime: fields 14, 15 of stat
    return ProcessSample(resident * _PAGE / 1e6, len(os.listdir(f"/proc/{pid}/fd")), int(fields[17]), cpu_s)


def flat(times_s: list[float], rss_mb: list[float], after_s: float, band_mb: float) -> tuple[bool, float]:
    """Whether memory after ``after_s`` stays within ``+-band_mb`` of its first value after it; the
    largest deviation (MB)."""
    later = [r for t, r in zip(times_s, rss_mb) if t >= after_s]
    if len(later) < 2:
        return True, 0.0
    deviation = max(abs(r - later[0]) for r in later)
    return deviation <= band_mb, deviation


class _Truth:
    """The newest ``<ns>/truth/pose`` sample (position ENU m, sim time s)."""

    def __init__(self):
        self.position_m: np.ndarray | None = None
        self.time_s = -1.0

    def __call__(self, sample) -> None:
        data = json.loads(sample.payload.to_bytes())
        self.position_m, self.time_s = np.array(data["position_enu_m"]), data["time_us"] * 1e-6


def soak(case_path: str | Path, minutes: float, out_root: Path, junk_hz: float = 0.0, every_s: float = 10.0,
         rss_band_mb: float = 5.0, report: Callable[[str], None] = lambda line: print(line, file=sys.stderr, flush=True)) -> dict:
    """Fly ``case_path`` on the real-time clock for ``minutes``, sampling both processes; the result
    (also written to ``<folder>/soak.json``)."""
    case = load_case(case_path)
    goal = np.array(case.goal.position_m)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(out_root) / f"{case.info.name}-soak-{stamp}"
    folder.mkdir(parents=True, exist_ok=True)
    namespace = f"soak-{stamp[-10:]}"
    mav_port, zenoh_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    plant = plant_config_for(case, SITL_PLANT, True)
    companion = companion_config_for(case, SITL_COMPANION, realtime=True)
    plant = dc.replace(plant, mavlink=dc.replace(plant.mavlink, urls=(f"udpin:127.0.0.1:{mav_port}",), gcs_urls=()),
                       zenoh=dc.replace(plant.zenoh, mode="peer", listen=(endpoint,), connect=(), namespace=namespace))
    companion = dc.replace(companion, mavlink=dc.replace(companion.mavlink, url=f"udpout:127.0.0.1:{mav_port}"),
                           zenoh=dc.replace(companion.zenoh, mode="peer", listen=(), connect=(endpoint,), namespace=namespace))
    plant_path, companion_path = write_configs(case, case_path, plant, companion, folder)
    py = sys.executable
    truth = _Truth()
    children: list[ChildProcess] = []
    rows: list[dict] = []
    junk = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(8)] if junk_hz > 0 else []
    rng = np.random.default_rng(7)
    try:
        with open_session("peer", connect=[endpoint]) as session:
            children.append(ChildProcess("sitl-plant", [py, "-m", "sitl_plant.server", "--config", str(plant_path)], folder / "plant.log"))
            session.declare_subscriber(topics.truth_pose(namespace), truth)
            deadline = time.monotonic() + 90.0
            while truth.time_s < 0:
                children[0].check()
                if time.monotonic() > deadline:
                    raise ChildFailed("sitl-plant", None, "no truth on Zenoh within 90 s\n" + children[0].tail())
                time.sleep(0.05)
            children.append(ChildProcess("ibvs-companion", [py, "-m", "companion.daemon", "--config", str(companion_path)],
                                         folder / "companion.log"))
            started = time.monotonic()
            next_sample, next_junk, last_cpu = started, started, {}
            junk_sent = 0
            while (now := time.monotonic()) < started + minutes * 60.0:
                for child in children:
                    child.check()
                if junk and now >= next_junk:
                    for _ in range(max(1, int(junk_hz * 0.05))):
                        junk[junk_sent % len(junk)].sendto(rng.bytes(int(rng.integers(1, 280))), ("127.0.0.1", mav_port))
                        junk_sent += 1
                    next_junk = now + 0.05
                if now >= next_sample:
                    row = {"wall_s": round(now - started, 1), "sim_s": round(truth.time_s, 2), "junk_sent": junk_sent}
                    if truth.position_m is not None:
                        row["error_m"] = round(float(np.linalg.norm(truth.position_m - goal)), 4)
                    for child in children:
                        s = sample_process(child.popen.pid)
                        before = last_cpu.get(child.name)  # (CPU s, wall s) at the last sample
                        cpu = 0.0 if before is None else 100.0 * (s.cpu_s - before[0]) / max(now - before[1], 1e-9)
                        last_cpu[child.name] = (s.cpu_s, now)
                        row[child.name] = {"rss_mb": round(s.rss_mb, 1), "fds": s.fds, "threads": s.threads, "cpu_pct": round(cpu, 1)}
                    rows.append(row)
                    report(_line(row))
                    next_sample = now + every_s
                time.sleep(0.01)
    finally:
        stop_all(reversed(children))
        for s in junk:
            s.close()
    result = _result(rows, minutes, junk_hz, rss_band_mb)
    (folder / "soak.json").write_text(json.dumps({**result, "samples": rows}, indent=1))
    _plot(rows, folder / "soak.png")
    result["folder"] = str(folder)
    return result


def _line(row: dict) -> str:
    parts = [f"soak: t={row['wall_s']:.0f} s sim={row['sim_s']:.1f} s"]
    if "error_m" in row:
        parts.append(f"error={row['error_m'] * 100:.1f} cm")
    for name in ("sitl-plant", "ibvs-companion"):
        if name in row:
            p = row[name]
            parts.append(f"{name}: {p['rss_mb']:.1f} MB {p['fds']} fds {p['threads']} threads {p['cpu_pct']:.0f}% CPU")
    return "  ".join(parts)


def _result(rows: list[dict], minutes: float, junk_hz: float, band_mb: float) -> dict:
    out = {"minutes": minutes, "junk_hz": junk_hz, "rss_band_mb": band_mb, "samples_taken": len(rows)}
    times = [r["wall_s"] for r in rows]
    verdicts = []
    for name in ("sitl-plant", "ibvs-companion"):
        rss = [r[name]["rss_mb"] for r in rows if name in r]
        if not rss:
            continue
        ok, deviation = flat(times[-len(rss):], rss, 60.0, band_mb)
        fds = [r[name]["fds"] for r in rows if name in r]
        threads = [r[name]["threads"] for r in rows if name in r]
        out[name] = {"rss_mb_first": rss[0], "rss_mb_last": rss[-1], "rss_deviation_after_60s_mb": round(deviation, 2),
                     "fds_min_max": [min(fds), max(fds)], "threads_min_max": [min(threads), max(threads)], "flat": ok}
        verdicts.append(ok)
    errors = [r["error_m"] for r in rows if "error_m" in r and r["wall_s"] >= 60.0]
    if errors:
        out["error_m_max_after_60s"] = max(errors)
    out["flat"] = all(verdicts) if verdicts else False
    return out


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (mem, err) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = np.array([r["wall_s"] for r in rows]) / 60.0
    for name in ("sitl-plant", "ibvs-companion"):
        mem.plot(t, [r[name]["rss_mb"] for r in rows], marker=".", label=name)
    mem.set_ylabel("resident memory (MB)")
    mem.legend()
    mem.grid(alpha=0.3)
    err.plot(t, [100 * r.get("error_m", np.nan) for r in rows], marker=".", color="tab:red")
    err.set_ylabel("position error (cm)")
    err.set_yscale("log")
    err.set_xlabel("wall time (min)")
    err.grid(alpha=0.3)
    fig.suptitle("ibvs-sitl soak: both processes, real-time clock")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
