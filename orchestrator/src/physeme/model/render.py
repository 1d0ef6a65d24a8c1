"""Pictures of a face model a person can look at: skin, muscles, markers.

Matplotlib (Agg) with a simple Lambert shading of the skin triangles, drawn
back to front; front and side views side by side in one PNG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection

FloatArray = npt.NDArray[np.float64]

# (name, view matrix rows: screen-x axis, screen-y axis, toward-viewer axis)
VIEWS: dict[str, FloatArray] = {
    "front": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    # Seen from the subject's left (+x): screen-x = −z (face points left on screen).
    "side": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
}


#: The light, fixed relative to the viewer: from a little above and left of the eye, so
#: every view is lit alike and both cheeks of a front view show (a light further to the
#: side left the far cheek of a coarse skin in the dark).
LIGHT = np.array([-0.3, 0.35, 0.89]) / np.linalg.norm([-0.3, 0.35, 0.89])


def draw_skin(
    ax: Axes,
    skin_vertices: FloatArray,
    skin_faces: npt.NDArray[np.int64],
    view: str = "front",
    alpha: float = 1.0,
    colors: FloatArray | None = None,
) -> None:
    """Draws a shaded skin mesh into ``ax`` as seen from ``view`` (painter's order).

    Args:
        skin_vertices: V × 3 mm. skin_faces: F × 3 vertex indices.
        colors: Optional F × 3 per-face base colours (default: skin tone).
    """
    v = skin_vertices @ VIEWS[view].T
    tri = v[skin_faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    facing = normals[:, 2] > 0
    shade = np.clip(0.25 + 0.75 * (normals @ LIGHT), 0.12, 1.0)
    order = np.argsort(tri[:, :, 2].mean(axis=1))
    order = order[facing[order]]
    base = np.array([0.93, 0.78, 0.68]) if colors is None else colors[order]
    rgba = np.column_stack([base * shade[order][:, None], np.full(len(order), alpha)])
    # Opaque skin gets edges of its own colour: no hairline seams between triangles.
    edges = rgba if alpha >= 0.99 else "none"
    ax.add_collection(
        PolyCollection(
            list(tri[order][:, :, :2]), facecolors=rgba, edgecolors=edges, linewidths=0.3
        )
    )


def render_views(
    path: Path,
    skin_vertices: FloatArray,
    skin_faces: npt.NDArray[np.int64],
    muscles: Sequence[tuple[str, Sequence[FloatArray]]] = (),
    markers: FloatArray | None = None,
    rigid: npt.NDArray[np.bool_] | None = None,
    title: str = "",
    views: Sequence[str] = ("front", "side"),
    skin_alpha: float = 0.55,
    muscle_points: Sequence[tuple[str, FloatArray]] = (),
) -> Path:
    """Writes a PNG with one panel per view.

    Args:
        skin_vertices: V × 3 mm. skin_faces: F × 3 vertex indices.
        muscles: (name, list of P × 3 polylines in mm), each drawn in its own colour.
        muscle_points: (name, K × 3 points in mm), e.g. a built model's muscle tet
            centroids, drawn as dots in the muscle's colour.
        markers: M × 3 mm; ``rigid`` marks the head-frame markers (drawn as squares).
    """
    fig, axes = plt.subplots(1, len(views), figsize=(6.5 * len(views), 7.5), dpi=110)
    axes = np.atleast_1d(axes)
    cmap = plt.get_cmap("tab20")
    for ax, view in zip(axes, views, strict=True):
        rot = VIEWS[view]
        draw_skin(ax, skin_vertices, skin_faces, view, skin_alpha)
        for k, (name, fibers) in enumerate(muscles):
            color = cmap(k % 20)
            for fiber in fibers:
                f = np.asarray(fiber) @ rot.T
                ax.plot(
                    f[:, 0],
                    f[:, 1],
                    color=color,
                    lw=2.0,
                    alpha=0.9,
                    label=name if fiber is fibers[0] else None,
                )
        for k, (name, points) in enumerate(muscle_points):
            if len(points) == 0:
                continue
            p = np.asarray(points) @ rot.T
            ax.scatter(p[:, 0], p[:, 1], s=2, color=cmap(k % 20), alpha=0.6, label=name)
        if markers is not None and len(markers):
            m = markers @ rot.T
            is_rigid = rigid if rigid is not None else np.zeros(len(m), dtype=bool)
            ax.scatter(m[~is_rigid, 0], m[~is_rigid, 1], s=6, c="k", zorder=5)
            ax.scatter(m[is_rigid, 0], m[is_rigid, 1], s=14, c="tab:blue", marker="s", zorder=5)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(view)
        ax.set_xlabel("mm")
    legend_count = len(muscles) + len(muscle_points)
    if legend_count:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(
            handles[:legend_count],
            labels[:legend_count],
            loc="lower center",
            ncol=5,
            fontsize=6,
            frameon=False,
        )
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.12 if legend_count else 0, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
