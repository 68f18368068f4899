"""How faithfully a flight controller's rate loop flies eq. 56's torque: applied against commanded.

``python -m ibvs_sitl.torque_fidelity RUN_FOLDER [--after S] [--max-lag-ms MS] [--plot FILE]``

The companion flies the law's torque ``tau`` (N m, body FLU) as body rates,
``rate_sp = gyro + tau / rate_gain_nm_s``, ``gyro`` being the HIGHRES_IMU sample
each SET_ATTITUDE_TARGET answers. So the torque it asked for is recovered from
its own tlog: ``tau = rate_gain_nm_s (rate_sp - gyro)`` per FLU axis, with the
gain of the run's ``companion.toml``. The torque the rotors really applied is
the plant's truth (``telemetry.npz``: ``torque_nm``, FLU, every physics step).

Per axis, over the run from ``--after`` seconds past the release: for each lag
from 0 to ``--max-lag-ms``, the applied torque that long after each command
against the command, fitted as ``applied = ratio x commanded`` (least squares
through zero); the lag with the highest correlation is reported. With the
plant's own emulated rate loop the ratio is 1 at lag 0 (tested); with PX4's
rate controller and allocation it is what ``docs/px4.md`` reports.

The FC's clock is the plant's (SITL: the plant stamps HIGHRES_IMU, or feeds
PX4 its HIL time), so tlog stamps and truth rows share one time axis.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.config import load_companion_config
from ibvs_common.mavlink_io import mavutil

__all__ = ["AxisFit", "commanded_torque", "fit_axes", "main"]

AXES = ("roll", "pitch", "yaw")
_RATES_IGNORED = 0b111  # SET_ATTITUDE_TARGET type_mask bits 0-2: body roll, pitch, yaw rate ignored


@dataclass(frozen=True)
class AxisFit:
    """Applied / commanded torque on one FLU axis at the best lag (s), its correlation and sample count."""

    axis: str
    ratio: float
    lag_s: float
    correlation: float
    samples: int


def commanded_torque(tlog: Path, rate_gain_nm_s) -> tuple[np.ndarray, np.ndarray]:
    """(time s in the FC's clock (N,), torque N m body FLU (N, 3)) of every rate setpoint in ``tlog``,
    each with the HIGHRES_IMU sample recorded last before it (the one it answers)."""
    log = mavutil.mavlink_connection(str(tlog))
    gain = np.asarray(rate_gain_nm_s, dtype=float)
    times, torques, gyro, gyro_t = [], [], None, None
    while (msg := log.recv_match(type=["HIGHRES_IMU", "SET_ATTITUDE_TARGET"])) is not None:
        if msg.get_type() == "HIGHRES_IMU":
            gyro, gyro_t = np.array([msg.xgyro, -msg.ygyro, -msg.zgyro]), msg.time_usec * 1e-6  # FRD -> FLU
        elif gyro is not None and not msg.type_mask & _RATES_IGNORED:
            rates = np.array([msg.body_roll_rate, -msg.body_pitch_rate, -msg.body_yaw_rate])
            times.append(gyro_t)
            torques.append(gain * (rates - gyro))
    log.close()
    return np.array(times), np.array(torques).reshape(-1, 3)


def fit_axes(command_t: np.ndarray, commanded: np.ndarray, truth_t: np.ndarray, applied: np.ndarray,
             max_lag_s: float = 0.08, lag_step_s: float = 0.001) -> list[AxisFit]:
    """Per FLU axis, the lag in [0, ``max_lag_s``] where the applied torque (at ``truth_t``) best
    follows the commanded one (at ``command_t``), and the ratio between them there."""
    fits = []
    lags = np.arange(0.0, max_lag_s + 1e-12, lag_step_s)
    for i, axis in enumerate(AXES):
        best = None
        c = commanded[:, i]
        for lag in lags:
            inside = command_t + lag <= truth_t[-1]
            a = np.interp(command_t[inside] + lag, truth_t, applied[:, i])
            ci = c[inside]
            if len(ci) < 10 or not np.any(ci):
                continue
            correlation = float(np.corrcoef(ci, a)[0, 1]) if np.std(a) > 0 else 0.0
            if best is None or correlation > best.correlation:
                best = AxisFit(axis, float(ci @ a / (ci @ ci)), float(lag), correlation, int(inside.sum()))
        fits.append(best if best is not None else AxisFit(axis, math.nan, math.nan, math.nan, 0))
    return fits


def run_fits(folder: Path, after_s: float, max_lag_s: float) -> tuple[list[AxisFit], dict]:
    """The fits of one run folder, and the series behind them (for the plot)."""
    config = load_companion_config(folder / "companion.toml", environ={})
    telemetry = np.load(folder / "telemetry.npz")
    if "release_time_s" not in telemetry.files:
        raise SystemExit(f"{folder}: telemetry.npz has no release_time_s (a run made before it was recorded)")
    t0 = float(telemetry["release_time_s"])
    truth_t, applied = telemetry["time_s"] + t0, telemetry["torque_nm"]
    command_t, commanded = commanded_torque(folder / "companion.tlog", config.output.rate_gain_nm_s)
    keep = (command_t >= t0 + after_s) & (command_t <= truth_t[-1])
    if keep.sum() < 10:
        raise SystemExit(f"{folder}: fewer than 10 rate setpoints after {after_s:g} s past the release")
    command_t, commanded = command_t[keep], commanded[keep]
    return fit_axes(command_t, commanded, truth_t, applied, max_lag_s), {
        "t0": t0, "command_t": command_t, "commanded": commanded, "truth_t": truth_t, "applied": applied}


def _plot(fits: list[AxisFit], series: dict, path: Path, window_s: float = 2.0) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t0, ct = series["t0"], series["command_t"]
    start = ct[0]
    shown = ct <= start + window_s
    truth_shown = (series["truth_t"] >= start) & (series["truth_t"] <= start + window_s)
    for ax, fit, i in zip(axes, fits, range(3)):
        ax.plot(series["truth_t"][truth_shown] - t0, series["applied"][truth_shown, i], color="tab:green", label="applied (plant truth)")
        ax.plot(ct[shown] - t0, series["commanded"][shown, i], color="tab:blue", lw=0.8, label="commanded (eq. 56, from the tlog)")
        ax.set_ylabel(f"{fit.axis} (N m)")
        ax.set_title(f"{fit.axis}: applied = {fit.ratio:.3f} x commanded, {fit.lag_s * 1e3:.0f} ms later (r = {fit.correlation:.3f})",
                     fontsize=9)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time since the release (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ibvs_sitl.torque_fidelity", description=__doc__.splitlines()[0])
    parser.add_argument("run_folder", type=Path, help="an ibvs-sitl run folder (companion.tlog, companion.toml, telemetry.npz)")
    parser.add_argument("--after", type=float, default=5.0, metavar="S", help="skip this much after the release (default 5 s)")
    parser.add_argument("--max-lag-ms", type=float, default=80.0, metavar="MS", help="largest lag tried (default 80 ms)")
    parser.add_argument("--plot", type=Path, metavar="FILE", help="also plot 2 s of both torques per axis into FILE (png)")
    args = parser.parse_args(argv)
    fits, series = run_fits(args.run_folder, args.after, args.max_lag_ms * 1e-3)
    print("| axis | applied / commanded | lag (ms) | correlation | setpoints |\n|---|---|---|---|---|")
    for f in fits:
        print(f"| {f.axis} | {f.ratio:.3f} | {f.lag_s * 1e3:.0f} | {f.correlation:.3f} | {f.samples} |")
    if args.plot:
        _plot(fits, series, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
