"""The run figure in the layout of the paper's Figures 7-13.

(a) position error (m, world x/y/z), (b) orientation error (rad: roll, pitch,
yaw - yaw*), (c) image-feature error (x_n, y_n, a_n, alpha), (d) image
trajectories of the landmarks (px), start o, end x, desired view +.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sitl_plant.camera import PinholeCamera  # noqa: E402
from ibvs_sitl.trajectory import Trajectory  # noqa: E402

__all__ = ["write_figure", "track_points"]


def track_points(frames: np.ndarray) -> np.ndarray:
    """Reorder each frame's points (M, n, 2) to follow the previous frame's (the moments need no
    correspondence, the plot does): the permutation with the smallest total displacement."""
    out = np.array(frames, dtype=float, copy=True)
    n = out.shape[1] if out.ndim == 3 else 0
    if n == 0 or n > 7:
        return out
    perms = np.array(list(itertools.permutations(range(n))))
    for k in range(1, len(out)):
        cost = np.linalg.norm(out[k][perms] - out[k - 1][None], axis=2).sum(axis=1)
        out[k] = out[k][perms[int(np.argmin(cost))]]
    return out


def write_figure(run: Trajectory, camera: PinholeCamera, desired_points: np.ndarray, title: str, path: Path) -> Path:
    """Draw the four panels of ``run`` into ``path`` (PNG) and return the path."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    t = run.time_s
    ax = axes[0, 0]
    for i, name in enumerate("xyz"):
        ax.plot(t, run.position_m[:, i] - run.goal_position_m[i], label=name)
    ax.set(title="(a) position error", xlabel="time (s)", ylabel="m")
    ax.legend()

    ax = axes[0, 1]
    euler = run.euler_rad
    ax.plot(t, euler[:, 0], label="roll")
    ax.plot(t, euler[:, 1], label="pitch")
    ax.plot(t, run.yaw_error_rad, label="yaw")
    ax.set(title="(b) orientation error", xlabel="time (s)", ylabel="rad")
    ax.legend()

    ax = axes[1, 0]
    err = run.feature_error
    for i, name in enumerate(["$x_n$ (m)", "$y_n$ (m)", "$a_n$ (m)", r"$\alpha$ (rad)"]):
        ax.plot(t, err[:, i], label=name)
    ax.set(title="(c) image-feature error", xlabel="time (s)")
    ax.legend()

    ax = axes[1, 1]
    if run.image_points.size:
        pixels = camera.to_pixels(track_points(run.image_points))
        for k in range(pixels.shape[1]):
            line = ax.plot(pixels[:, k, 0], pixels[:, k, 1], lw=1)[0]
            ax.plot(*pixels[0, k], "o", color=line.get_color())
            ax.plot(*pixels[-1, k], "x", color=line.get_color())
    desired_px = camera.to_pixels(desired_points)
    ax.plot(desired_px[:, 0], desired_px[:, 1], "k+", ms=12, label="desired")
    ax.set(title="(d) image trajectories", xlabel="u (px)", ylabel="v (px)", xlim=(0, camera.width_px), ylim=(camera.height_px, 0))
    ax.set_aspect("equal")
    ax.legend(loc="upper right")

    fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
