"""Quick-look figure of a take: a few markers' trajectories and a gap chart.

Uses matplotlib's object API on an Agg canvas, so it never touches pyplot's global
state or needs a display.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from physeme.capture.take import MarkerTake

#: Markers drawn in the trajectory panels when none are named.
DEFAULT_TRAJECTORY_MARKERS = 4
_GAP_COLORS = ListedColormap(["#e8e8e8", "#d62728"])  # present, missing (red)


def plot_take(
    take: MarkerTake, path: Path | str, *, markers: Sequence[str] | None = None, dpi: int = 100
) -> Path:
    """Writes a PNG: x, y, z over time for a few markers, and missing samples in red.

    Args:
        take: The take to draw.
        path: The .png file to write.
        markers: Markers for the trajectory panels; default: up to 4 spread over the
            take's marker list.
        dpi: Resolution.

    Returns:
        ``path``.
    """
    path = Path(path)
    if markers is None:
        count = min(DEFAULT_TRAJECTORY_MARKERS, take.n_markers)
        picks = np.linspace(0, take.n_markers - 1, count).round().astype(int)
        columns = sorted(set(picks.tolist()))
    else:
        columns = take.marker_index(markers)
    times = take.times_s()
    gap_height = max(2.0, min(0.12 * take.n_markers, 8.0))
    figure = Figure(figsize=(10, 6 + gap_height), layout="constrained")
    FigureCanvasAgg(figure)
    grid = figure.add_gridspec(4, 1, height_ratios=[2, 2, 2, gap_height])
    title = take.source.name if take.source is not None else "take"
    for axis in range(3):
        ax = figure.add_subplot(grid[axis])
        for column in columns:
            ax.plot(times, take.positions[:, column, axis], lw=0.8, label=take.marker_names[column])
        ax.set_ylabel(f"{'xyz'[axis]} (mm)")
        ax.grid(alpha=0.3)
        if axis == 0:
            ax.set_title(f"{title}: {take.n_markers} markers, {take.rate_hz:g} Hz")
            ax.legend(loc="upper right", fontsize="small", ncols=min(4, len(columns)))
        ax.tick_params(labelbottom=False)
    gaps = figure.add_subplot(grid[3])
    missing = ~take.visible().T  # markers × frames
    gaps.imshow(
        missing.astype(np.uint8),
        aspect="auto",
        interpolation="nearest",
        cmap=_GAP_COLORS,
        vmin=0,
        vmax=1,
        extent=(0.0, take.duration_s, take.n_markers - 0.5, -0.5),
    )
    if take.n_markers <= 60:
        gaps.set_yticks(range(take.n_markers), take.marker_names, fontsize=6)
    gaps.set_ylabel("marker")
    gaps.set_xlabel("time (s)")
    gaps.set_title(
        f"missing samples (red): {100 * take.missing_fraction():.2f} %", fontsize="medium"
    )
    figure.savefig(path, dpi=dpi, format="png")
    return path
