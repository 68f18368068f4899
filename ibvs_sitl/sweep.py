"""``ibvs-sitl sweep``: a study's flights on this host's CPUs or on a Ray cluster, its table as it
grows, ``--resume``, and the summary.

A study lives in one folder, ``<out>/sweep-<first case>-<UTC time>/``: ``study.json`` (the
:class:`~ibvs_sitl.study.StudySpec`), ``results.csv`` and ``results.parquet`` (one row per run,
:mod:`ibvs_sitl.study_table`), and ``summary.png`` (:mod:`ibvs_sitl.study_figure`). Flights run
in a local process pool (``jobs`` workers, default one per usable CPU) or, with ``cluster``, as
Ray tasks (:mod:`ibvs_sitl.ray_cluster`). Resuming a folder flies only the runs its table does not
hold yet (a failed row is flown again). Ctrl-C cancels the flights not done and keeps the table.
The summary: runs, failed, converged share, convergence time median / p90 / max (s), final error
median / max (m), wall time (s) and where the flights ran.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from ibvs_sitl.study import Flight, StudySpec, failed_row, fly, plan
from ibvs_sitl.study_figure import plot_study
from ibvs_sitl.study_table import StudyTable

__all__ = ["new_study", "resume_spec", "run_study", "flights_local", "eta_text"]

SPEC_FILE = "study.json"


def new_study(spec: StudySpec, out_root: Path) -> Path:
    """A new study folder under ``out_root`` with ``spec`` written in it."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(out_root) / f"sweep-{Path(spec.cases[0]).stem}-{stamp}"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SPEC_FILE).write_text(json.dumps(spec.to_json(), indent=2) + "\n")
    return folder


def resume_spec(folder: Path) -> StudySpec:
    """The spec of the study in ``folder``; ValueError if it holds none."""
    path = Path(folder) / SPEC_FILE
    if not path.is_file():
        raise ValueError(f"--resume {folder}: no {SPEC_FILE} there (not a sweep folder)")
    return StudySpec.from_json(json.loads(path.read_text()))


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the study's process handles Ctrl-C and ends the pool


def flights_local(flights: Iterable[Flight], jobs: int | None = None) -> Iterator[dict | None]:
    """Each flight's row as it finishes, from ``jobs`` worker processes (None while none does).

    Ctrl-C is taken as a flag and raised as KeyboardInterrupt between two waits: raised inside
    ``wait`` it can leave a future's lock held, and the pool's shutdown then waits forever."""
    interrupted = []
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True)) if main else None
    with ProcessPoolExecutor(max_workers=jobs or len(os.sched_getaffinity(0)), initializer=_ignore_sigint) as pool:
        pending = {pool.submit(fly, f): f for f in flights}
        try:
            while pending:
                if interrupted:
                    raise KeyboardInterrupt
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for future in done:
                    flight = pending.pop(future)
                    try:
                        yield future.result()
                    except Exception as exc:  # noqa: BLE001 - a worker process died under it
                        yield failed_row(flight, f"worker process lost: {type(exc).__name__}: {exc}")
                if not done:
                    yield None
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            if main:
                signal.signal(signal.SIGINT, previous)


def run_study(spec: StudySpec, folder: Path, jobs: int | None = None, cluster: str | None = None, max_retries: int = 3,
              progress: Callable[[int, int, int, float | None], None] | None = None) -> tuple[dict, Path]:
    """Fly the runs of ``spec`` that ``folder``'s table lacks; (summary, folder). ``progress(done,
    failed, total, eta_s)`` as rows arrive. Ctrl-C (KeyboardInterrupt) leaves the table complete
    up to the runs done."""
    table = StudyTable(folder, spec.columns, keep=lambda row: not row["error"])
    have = {row["run"] for row in table.rows()}
    todo = [f for f in plan(spec) if f.run not in have]
    if cluster is not None:
        from ibvs_sitl.ray_cluster import flights_on_cluster

        rows, where = flights_on_cluster(todo, None if cluster == "" else cluster, max_retries), f"Ray cluster {cluster or 'RAY_ADDRESS'}"
    else:
        jobs = jobs or len(os.sched_getaffinity(0))
        rows, where = flights_local(todo, jobs), f"{jobs} local processes"
    started = time.perf_counter()
    done = failed = 0
    try:
        for row in rows if todo else ():
            if row is not None:
                table.append(row)
                done += 1
                failed += bool(row["error"])
            if progress is not None:
                elapsed = time.perf_counter() - started
                eta = elapsed / done * (len(todo) - done) if done else None
                progress(len(have) + done, failed, spec.size, eta)
    finally:
        rows.close()
        table.close()
    all_rows = table.sorted_rows()
    summary = _summary(spec, all_rows, time.perf_counter() - started, where, len(todo))
    plot_study(spec, all_rows, summary, folder / "summary.png")
    return summary, folder


def _summary(spec: StudySpec, rows: list[dict], wall_s: float, where: str, flown: int) -> dict:
    ok = [r for r in rows if not r["error"]]
    times = np.array([r["convergence_time_s"] for r in ok if r["converged"]], dtype=float)
    errors = np.array([r["final_position_error_m"] for r in ok], dtype=float)

    def stat(values: np.ndarray, fn) -> float | None:
        return round(float(fn(values)), 3) if values.size else None

    return {
        "cases": " ".join(Path(c).stem for c in spec.cases), "runs": len(rows), "flown_now": flown,
        "failed": len(rows) - len(ok), "converged": int(times.size),
        "converged_share": round(times.size / len(rows), 3) if rows else None,
        "convergence_time_median_s": stat(times, np.median), "convergence_time_p90_s": stat(times, lambda v: np.percentile(v, 90)),
        "convergence_time_max_s": stat(times, np.max), "final_error_median_m": stat(errors, np.median),
        "final_error_max_m": stat(errors, np.max), "diverged": sum(bool(r["diverged"]) for r in ok),
        "wall_time_s": round(wall_s, 1), "flights_per_s": round(flown / wall_s, 2) if wall_s > 0 and flown else None,
        "where": where, "kind": "two-process lockstep SITL" if spec.sitl else "in process",
    }


def eta_text(eta_s: float | None) -> str:
    if eta_s is None or not math.isfinite(eta_s):
        return "ETA -"
    minutes, seconds = divmod(int(round(eta_s)), 60)
    return f"ETA {minutes}:{seconds:02d}"
