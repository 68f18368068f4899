"""``ibvs-sitl sweep``: Monte-Carlo runs of one case, in process, on every usable CPU.

Run ``i`` of ``N`` is the case with the noise seed ``seed + i``, and, when asked, its start
position moved by up to ``start_jitter_m`` (uniform, world x and y; m) and its spring and damping
gains scaled by a factor in ``1 +- gain_jitter`` (uniform), all drawn from ``seed + i`` so that a
run can be repeated alone. Writes ``<out>/sweep-<case>-<UTC time>/results.csv`` (one row per run)
and ``summary.png`` (the distribution of convergence times, and the final error against the start
offset), and returns the summary: runs, converged share, convergence time median / p90 / max (s),
final error median / max (m), wall time (s).
"""

from __future__ import annotations

import csv
import dataclasses as dc
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from ibvs_sitl.case import Case, load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize

__all__ = ["SweepSpec", "run_case", "sweep", "varied_case"]

COLUMNS = ("run", "seed", "start_x_m", "start_y_m", "start_z_m", "start_offset_m", "gain_scale", "converged", "convergence_time_s",
           "final_position_error_m", "final_yaw_error_rad", "max_tilt_rad", "residual_p2p_m", "diverged")


@dc.dataclass(frozen=True)
class SweepSpec:
    """What a sweep varies (see the module docstring)."""

    runs: int = 100
    seed: int = 0
    start_jitter_m: float = 0.0
    gain_jitter: float = 0.0

    def __post_init__(self) -> None:
        if self.runs < 1 or not (self.start_jitter_m >= 0 and 0 <= self.gain_jitter < 1):
            raise ValueError("runs >= 1, start_jitter_m >= 0, 0 <= gain_jitter < 1")


def varied_case(case: Case, spec: SweepSpec, i: int) -> tuple[Case, float]:
    """Run ``i``'s case and its gain scale."""
    seed = spec.seed + i
    rng = np.random.default_rng(seed)
    dx, dy = rng.uniform(-spec.start_jitter_m, spec.start_jitter_m, 2) if spec.start_jitter_m else (0.0, 0.0)
    scale = float(rng.uniform(1 - spec.gain_jitter, 1 + spec.gain_jitter)) if spec.gain_jitter else 1.0
    x, y, z = case.start.position_m
    start = dc.replace(case.start, position_m=(x + float(dx), y + float(dy), z))
    c = case.controller
    controller = dc.replace(c, k_spring=tuple(scale * k for k in c.k_spring), k_v=tuple(scale * k for k in c.k_v),
                            gamma=scale * c.gamma)
    return dc.replace(case, start=start, controller=controller, info=dc.replace(case.info, seed=seed)), scale


def run_case(args: tuple[Case, SweepSpec, int]) -> dict:
    """One run (a worker process's job): the CSV row of run ``i``."""
    case, spec, i = args
    varied, scale = varied_case(case, spec, i)
    started = time.perf_counter()
    run = simulate(varied)
    s = summarize(run, varied.info.name, time.perf_counter() - started, "in-process", varied.controller_mode,
                  varied.timing.setpoint_rate_hz)
    offset = math.dist(varied.start.position_m, case.start.position_m)
    return {"run": i, "seed": varied.info.seed, **dict(zip(("start_x_m", "start_y_m", "start_z_m"), varied.start.position_m)),
            "start_offset_m": offset, "gain_scale": scale, **{k: s[k] for k in COLUMNS[7:-1]}, "diverged": run.diverged}


def sweep(case_path: str | Path, spec: SweepSpec, out_root: Path, jobs: int | None = None,
          progress: Callable[[int, int], None] | None = None) -> tuple[dict, Path]:
    """Run the sweep (``jobs`` worker processes, default one per usable CPU); (summary, folder)."""
    case = load_case(case_path)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(out_root) / f"sweep-{case.info.name}-{stamp}"
    folder.mkdir(parents=True, exist_ok=True)
    jobs = jobs or len(os.sched_getaffinity(0))
    started = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for row in pool.map(run_case, [(case, spec, i) for i in range(spec.runs)]):
            rows.append(row)
            if progress is not None:
                progress(len(rows), spec.runs)
    wall = time.perf_counter() - started
    with open(folder / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    summary = _summary(case.info.name, rows, wall, jobs)
    _plot(rows, summary, folder / "summary.png")
    return summary, folder


def _summary(name: str, rows: list[dict], wall_s: float, jobs: int) -> dict:
    times = np.array([r["convergence_time_s"] for r in rows if r["converged"]], dtype=float)
    errors = np.array([r["final_position_error_m"] for r in rows], dtype=float)

    def stat(values: np.ndarray, fn) -> float | None:
        return round(float(fn(values)), 3) if values.size else None

    return {
        "case": name, "runs": len(rows), "converged": int(times.size), "converged_share": round(times.size / len(rows), 3),
        "convergence_time_median_s": stat(times, np.median), "convergence_time_p90_s": stat(times, lambda v: np.percentile(v, 90)),
        "convergence_time_max_s": stat(times, np.max), "final_error_median_m": stat(errors, np.median),
        "final_error_max_m": stat(errors, np.max), "diverged": sum(bool(r["diverged"]) for r in rows),
        "wall_time_s": round(wall_s, 1), "jobs": jobs,
    }


def _plot(rows: list[dict], summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times = [r["convergence_time_s"] for r in rows if r["converged"]]
    errors_cm = [100 * r["final_position_error_m"] for r in rows]
    by_gain = len({r["gain_scale"] for r in rows}) > 1
    by_start = len({r["start_offset_m"] for r in rows}) > 1
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.hist(times, bins=min(30, max(5, len(times) // 3)), color="tab:blue", edgecolor="white")
    a.set_xlabel("convergence time (s)")
    a.set_ylabel("runs")
    a.set_title(f"{summary['case']}: {summary['converged']}/{summary['runs']} converged (<= 5 cm, 0.02 rad), "
                f"median {summary['convergence_time_median_s']} s", fontsize=10)
    if by_gain or by_start:
        b.scatter([r["gain_scale"] if by_gain else r["start_offset_m"] for r in rows], errors_cm,
                  c=["tab:green" if r["converged"] else "tab:red" for r in rows], s=14)
        b.set_xlabel("gain scale (spring, damping)" if by_gain else "start moved by (m)")
        b.set_ylabel("final position error (cm)")
    else:
        b.hist(errors_cm, bins=min(30, max(5, len(rows) // 3)), color="tab:green", edgecolor="white")
        b.set_xlabel("final position error (cm)")
        b.set_ylabel("runs")
    b.set_title(f"{summary['runs']} runs in {summary['wall_time_s']} s on {summary['jobs']} CPUs", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
