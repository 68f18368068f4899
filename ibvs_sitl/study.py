"""A study: what ``ibvs-sitl sweep`` varies, the flights it plans, and one flight as a table row.

A :class:`StudySpec` names one or more cases and what varies over them:

* ``runs`` seeds per grid point: run ``i`` of a point draws its noise and its variations from
  ``seed + i``, the same seeds at every point of the grid, so that points are compared on the same
  noise;
* ``start_jitter_m``: each start moved by up to this much in world x and y (uniform, m);
* ``gain_jitter``: the spring and damping gains (``k_spring``, ``k_v``, ``gamma``) scaled by a
  factor in ``1 +- gain_jitter`` (uniform);
* ``grid``: axes ``(section.name, values)`` over any case value, flown as their Cartesian product;
* ``settings``: ``(section.name, value)`` set on every run (e.g. ``case.duration_s``).

:func:`plan` lists the :class:`Flight` s in order; :func:`fly` flies one (in process, or as a
two-process lockstep SITL run on free loopback ports when ``sitl``) and returns its row: the
:data:`COLUMNS`, the grid's values under their keys, the error if it failed (a flight that raises
is a failed row, never a lost study) and the ``ibvs-sitl run`` command that repeats it alone. A
flight carries its case's parsed TOML, so a worker on another host needs the project installed but
not the case file.
"""

from __future__ import annotations

import dataclasses as dc
import itertools
import math
import shlex
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ibvs_common.overrides import apply_settings, format_setting
from ibvs_common.tomlconfig import ConfigError, load_toml_with_base
from ibvs_sitl.case import case_from_dict
from ibvs_sitl.shipped import resolve_case

__all__ = ["COLUMNS", "StudySpec", "Flight", "plan", "fly", "failed_row"]

RESULT_COLUMNS = ("converged", "convergence_time_s", "final_position_error_m", "final_yaw_error_rad", "max_tilt_rad",
                  "residual_p2p_m", "diverged")
COLUMNS = ("run", "case", "seed", "start_x_m", "start_y_m", "start_z_m", "start_offset_m", "gain_scale",
           *RESULT_COLUMNS, "error", "command")
"""A row's columns; a grid's keys come after ``case``."""


@dc.dataclass(frozen=True)
class StudySpec:
    """What a study varies (see the module docstring); ``cases``: shipped case names or files."""

    cases: tuple[str, ...] = ("case6",)
    runs: int = 100
    seed: int = 0
    start_jitter_m: float = 0.0
    gain_jitter: float = 0.0
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    settings: tuple[tuple[str, Any], ...] = ()
    sitl: bool = False

    def __post_init__(self) -> None:
        if self.runs < 1 or not (self.start_jitter_m >= 0 and 0 <= self.gain_jitter < 1):
            raise ValueError("runs >= 1, start_jitter_m >= 0, 0 <= gain_jitter < 1")
        if not self.cases:
            raise ValueError("a study needs at least one case")
        keys = [k for k, _ in self.grid]
        if len(set(keys)) != len(keys) or any(not values for _, values in self.grid):
            raise ValueError("each --grid key once, with at least one value")

    @property
    def grid_keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid)

    @property
    def columns(self) -> tuple[str, ...]:
        return COLUMNS[:2] + self.grid_keys + COLUMNS[2:]

    @property
    def size(self) -> int:
        return len(self.cases) * math.prod(len(v) for _, v in self.grid) * self.runs

    def to_json(self) -> dict:
        return {**dc.asdict(self), "grid": [[k, list(v)] for k, v in self.grid], "settings": [list(s) for s in self.settings]}

    @classmethod
    def from_json(cls, data: dict) -> StudySpec:
        return cls(**{**data, "cases": tuple(data["cases"]), "grid": tuple((k, tuple(v)) for k, v in data["grid"]),
                      "settings": tuple((k, v) for k, v in data["settings"])})


@dc.dataclass(frozen=True)
class Flight:
    """One run of a study: its index, the case as the user named it and its parsed TOML (``base``
    followed), the seed, the grid point and fixed settings, and what to vary from the seed."""

    run: int
    case: str
    case_data: dict
    seed: int
    grid_point: tuple[tuple[str, Any], ...]
    settings: tuple[tuple[str, Any], ...]
    start_jitter_m: float
    gain_jitter: float
    sitl: bool


def plan(spec: StudySpec) -> list[Flight]:
    """Every flight of ``spec``, in run order: case, then grid point, then seed. Raises
    :class:`ConfigError` if a case cannot be found or parsed."""
    flights = []
    for name in spec.cases:
        data = load_toml_with_base(resolve_case(name), "case")
        for point in itertools.product(*(values for _, values in spec.grid)):
            for i in range(spec.runs):
                flights.append(Flight(len(flights), name, data, spec.seed + i, tuple(zip(spec.grid_keys, point)),
                                      spec.settings, spec.start_jitter_m, spec.gain_jitter, spec.sitl))
    return flights


def _variations(flight: Flight) -> tuple[tuple[tuple[str, Any], ...], tuple[float, float, float], float]:
    """The settings the seed draws (start, gains) over the flight's own, the case's start before
    them (world ENU, m) and the gain scale."""
    base = case_from_dict(apply_settings(flight.case_data, flight.settings + flight.grid_point), flight.case)
    rng = np.random.default_rng(flight.seed)
    dx, dy = rng.uniform(-flight.start_jitter_m, flight.start_jitter_m, 2) if flight.start_jitter_m else (0.0, 0.0)
    scale = float(rng.uniform(1 - flight.gain_jitter, 1 + flight.gain_jitter)) if flight.gain_jitter else 1.0
    drawn = [("case.seed", flight.seed)]
    if flight.start_jitter_m:
        x, y, z = base.start.position_m
        drawn.append(("start.position_m", [x + float(dx), y + float(dy), z]))
    if flight.gain_jitter:
        c = base.controller
        drawn += [("controller.k_spring", [scale * k for k in c.k_spring]), ("controller.k_v", [scale * k for k in c.k_v]),
                  ("controller.gamma", scale * c.gamma)]
    return flight.settings + flight.grid_point + tuple(drawn), base.start.position_m, scale


def _command(flight: Flight, settings) -> str:
    words = ["ibvs-sitl", "run", flight.case] + ([] if flight.sitl else ["--in-process"])
    for key, value in settings:
        words += ["--seed", str(value)] if key == "case.seed" else ["--set", format_setting(key, value)]
    return shlex.join(words)


def _summary(flight: Flight, settings) -> tuple[dict, bool | None]:
    """The flight's summary (the keys of ``ibvs-sitl run --json``) and whether it diverged."""
    from ibvs_sitl.closed_loop import simulate
    from ibvs_sitl.metrics import summarize

    if not flight.sitl:
        case = case_from_dict(apply_settings(flight.case_data, settings), flight.case)
        started = time.perf_counter()
        run = simulate(case)
        return summarize(run, case.info.name, time.perf_counter() - started, "in-process", case.controller_mode,
                         case.timing.setpoint_rate_hz), bool(run.diverged)
    from ibvs_sitl.orchestrator import SitlOptions, run_sitl

    # the case as one file on this worker (its host may not have the user's), the run folder
    # thrown away with it: the row keeps the numbers, its command repeats the flight
    with tempfile.TemporaryDirectory(prefix="ibvs-study-") as tmp:
        path = Path(tmp) / "case.toml"
        path.write_text(tomli_w.dumps(flight.case_data))
        summary, _ = run_sitl(path, SitlOptions(settings=settings, cpu=-1, log_level="WARNING"), Path(tmp) / "runs")
    return summary, "diverged" in summary["failsafe_events"]


def failed_row(flight: Flight, error: str) -> dict:
    """The row of a flight that did not end with numbers: ``error`` says why."""
    return {"run": flight.run, "case": flight.case, **dict(flight.grid_point), "seed": flight.seed,
            **{k: None for k in COLUMNS[3:]}, "error": error}


def fly(flight: Flight) -> dict:
    """Fly one run; its row (every column; ``error`` set and the results empty if it failed)."""
    row = failed_row(flight, None)
    try:
        settings, start, scale = _variations(flight)
        row["command"] = _command(flight, settings)
        summary, diverged = _summary(flight, settings)
        moved = dict(settings).get("start.position_m", start)
        row.update(zip(("start_x_m", "start_y_m", "start_z_m"), moved), start_offset_m=math.dist(moved, start),
                   gain_scale=scale, **{k: summary[k] for k in RESULT_COLUMNS[:-1]}, diverged=diverged)
    except ConfigError as exc:
        row["error"] = f"bad case: {exc}"
    except Exception as exc:  # noqa: BLE001 - any flight's failure is its row, not the study's end
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row
