"""A study's summary figure (``summary.png``): the convergence-time distribution, the final error
against each value the study varies (the grid's keys, the gain scale, the start offset, the
case), and for a two-key grid a heat map of the converged share with the median convergence time
written in each cell. Failed rows are left out and counted in the title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ibvs_sitl.study import StudySpec

__all__ = ["plot_study"]


def _varied(spec: StudySpec, rows: list[dict]) -> list[tuple[str, str]]:
    """(column, axis label) of each value the study varies."""
    out = [(key, key) for key in spec.grid_keys if len({str(r[key]) for r in rows}) > 1]
    if spec.gain_jitter:
        out.append(("gain_scale", "gain scale (spring, damping)"))
    if spec.start_jitter_m:
        out.append(("start_offset_m", "start moved by (m)"))
    if len(spec.cases) > 1:
        out.append(("case", "case"))
    return out


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_study(spec: StudySpec, rows: list[dict], summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if not r["error"]]
    varied = _varied(spec, ok)[:4]
    heat = len(spec.grid) == 2 and all(len(v) > 1 for _, v in spec.grid)
    panels = 1 + len(varied) + heat
    columns = min(3, panels)
    rows_of_panels = -(-panels // columns)
    fig, grid = plt.subplots(rows_of_panels, columns, figsize=(4.8 * columns, 3.9 * rows_of_panels), squeeze=False)
    axes = list(grid.flat)
    for ax in axes[panels:]:
        ax.set_visible(False)
    times = [r["convergence_time_s"] for r in ok if r["converged"]]
    axes[0].hist(times, bins=min(30, max(5, len(times) // 3)), color="tab:blue", edgecolor="white")
    axes[0].set_xlabel("convergence time (s)")
    axes[0].set_ylabel("runs")
    axes[0].set_title(f"{summary['converged']}/{summary['runs']} converged (<= 5 cm, 0.02 rad)"
                      + (f", {summary['failed']} failed" if summary["failed"] else "")
                      + f"\nmedian {summary['convergence_time_median_s']} s", fontsize=9)
    colours = ["tab:green" if r["converged"] else "tab:red" for r in ok]
    errors_cm = [100 * r["final_position_error_m"] for r in ok]
    for ax, (column, label) in zip(axes[1:], varied):
        values = [r[column] for r in ok]
        if _numeric(values):
            ax.scatter(values, errors_cm, c=colours, s=14)
        else:
            names = sorted({str(v) for v in values})
            x = [names.index(str(v)) + np.random.default_rng(i).uniform(-0.15, 0.15) for i, v in enumerate(values)]
            ax.scatter(x, errors_cm, c=colours, s=14)
            ax.set_xticks(range(len(names)), names, fontsize=8, rotation=20)
        ax.set_xlabel(label)
        ax.set_ylabel("final position error (cm)")
        ax.set_yscale("log" if errors_cm and max(errors_cm) > 20 * max(min(errors_cm), 1e-3) else "linear")
        ax.set_title("green: converged, red: not", fontsize=9)
    if heat:
        _heat_map(axes[panels - 1], spec, ok)
    fig.suptitle(f"{summary['cases']} ({summary['kind']}): {summary['runs']} runs, {summary['wall_time_s']} s on "
                 f"{summary['where']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _heat_map(ax, spec: StudySpec, rows: list[dict]) -> None:
    (kx, xs), (ky, ys) = spec.grid
    share = np.full((len(ys), len(xs)), np.nan)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            cell = [r for r in rows if str(r[kx]) == str(x) and str(r[ky]) == str(y)]
            if not cell:
                continue
            share[j, i] = np.mean([bool(r["converged"]) for r in cell])
            t = [r["convergence_time_s"] for r in cell if r["converged"]]
            ax.text(i, j, f"{np.median(t):.1f} s" if t else "-", ha="center", va="center", fontsize=8)
    image = ax.imshow(share, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(xs)), [str(x) for x in xs], fontsize=8)
    ax.set_yticks(range(len(ys)), [str(y) for y in ys], fontsize=8)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title("converged share (median convergence time)", fontsize=9)
    ax.figure.colorbar(image, ax=ax, fraction=0.046)
