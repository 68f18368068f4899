"""Run metrics: convergence, residual oscillation, the summary of one run.

Convergence (the project's definition, used by every report): position error
<= 0.05 m and |yaw error| <= 0.02 rad from ``convergence_time_s`` to the end
of the run.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_sitl.trajectory import Trajectory

__all__ = ["POSITION_TOLERANCE_M", "YAW_TOLERANCE_RAD", "convergence_time", "residual_p2p", "summarize"]

POSITION_TOLERANCE_M = 0.05
YAW_TOLERANCE_RAD = 0.02


def convergence_time(run: Trajectory) -> float | None:
    """First time (s) after which the run stays within tolerance to its end; None if it never does."""
    inside = (run.position_error_m <= POSITION_TOLERANCE_M) & (np.abs(run.yaw_error_rad) <= YAW_TOLERANCE_RAD)
    if run.diverged or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(run.time_s[0] if outside.size == 0 else run.time_s[outside[-1] + 1])


def residual_p2p(run: Trajectory, window_s: float = 10.0) -> float:
    """Largest per-axis peak-to-peak position error (m) over the last ``window_s``."""
    last = run.time_s >= run.time_s[-1] - window_s
    return float(np.ptp(run.position_m[last] - run.goal_position_m, axis=0).max())


def summarize(run: Trajectory, case_name: str, wall_time_s: float, output_mode: str = "in-process",
              controller: str = "paper", control_rate_hz: float | None = None) -> dict:
    """The run's summary: the keys of ``ibvs-sitl run --json``."""
    sim_time = float(run.time_s[-1]) if run.time_s.size else 0.0
    t_conv = convergence_time(run)
    return {
        "case": case_name,
        "controller": controller,
        "output_mode": output_mode,
        "control_rate_hz": control_rate_hz,
        "sim_time_s": round(sim_time, 3),
        "wall_time_s": round(wall_time_s, 3),
        "real_time_factor": round(sim_time / wall_time_s, 2) if wall_time_s > 0 else math.inf,
        "converged": t_conv is not None,
        "convergence_time_s": t_conv,
        "final_position_error_m": float(run.position_error_m[-1]),
        "final_yaw_error_rad": float(run.yaw_error_rad[-1]),
        "final_feature_error": [float(v) for v in run.feature_error[-1]],
        "max_tilt_rad": float(run.tilt_rad.max()),
        "residual_p2p_m": residual_p2p(run),
        "frames_published": run.frames_taken,
        "frames_used": run.frames_taken - run.frames_dropped,
        "setpoints_received": run.control_steps,
        "failsafe_events": ["diverged"] if run.diverged else [],
    }
