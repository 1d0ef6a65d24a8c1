"""Inverting one capture on this machine, without the store or a cluster.

``physeme invert CAPTURE --model BUNDLE`` runs here: the capture's markers are
mapped to the model's marker order by name, solved frame by frame in one
worker (each frame warm-started from the previous good one; the same
:func:`~physeme.jobs.shard_run.iter_shard` path the job runner uses), and the
per-frame results are written as ``results.npz`` + ``results.json`` with a PNG
of activation curves and residuals.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from physeme.capture.errors import CaptureError
from physeme.capture.readers import read_markers
from physeme.jobs.shard_run import EndKind, ShardEnd, iter_shard
from physeme.jobs.slots import ModelWorker
from physeme.jobs.tasks import ShardTask
from physeme.model.bundle import read_bundle
from physeme.store.results import FrameRow

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class InverseRun:
    """What ``invert_capture`` produced."""

    frames: int
    converged: int
    marker_rms_mm: FloatArray  # per frame, NaN for failed frames
    activations: FloatArray  # frames × muscles
    jaw: FloatArray  # frames × 3 (rad, m, m)
    muscle_names: list[str]
    seconds_per_frame: FloatArray
    results_path: Path
    plot_path: Path


def markers_in_model_order(capture: Path, model_names: list[str]) -> FloatArray:
    """The capture's markers (frames × model markers × 3, metres), columns by name.

    Raises:
        CaptureError: the capture shares no marker name with the model.
    """
    take = read_markers(capture)
    index = {name: i for i, name in enumerate(take.marker_names)}
    missing = [name for name in model_names if name not in index]
    if len(missing) == len(model_names):
        raise CaptureError(
            f"{capture}: none of its markers is named like the model's markers "
            f"(model: {model_names[0]}...; capture: {take.marker_names[0]}...)"
        )
    out = np.full((take.n_frames, len(model_names), 3), np.nan)
    for column, name in enumerate(model_names):
        if name in index:
            out[:, column] = take.positions[:, index[name]] * 1e-3
    return out


def invert_capture(
    capture: Path,
    model: Path,
    out: Path,
    settings: dict[str, object] | None = None,
    progress: Callable[[int, int], None] | None = None,
    stride: int = 1,
) -> InverseRun:
    """Solves every ``stride``-th frame of ``capture`` for activations and jaw on ``model``
    (stride > 1 for a quick look at a long take: each solved frame warm-starts from the
    previous solved one)."""
    if stride < 1:
        raise ValueError("stride must be >= 1")
    bundle = read_bundle(model)
    markers = markers_in_model_order(capture, bundle.marker_names)[::stride]
    frames = len(markers)
    task = ShardTask(
        job_id=0,
        shard_id=0,
        take_id=0,
        attempt=1,
        holder="local",
        model_path=str(bundle.path),
        first_frame=0,
        commit_start=0,
        end=frames,
        markers_m=markers,
        settings=dict(settings or {}),
    )
    worker = ModelWorker()
    rows: list[FrameRow] = []
    end: ShardEnd | None = None
    try:
        worker.ensure_model(str(bundle.path))
        for event in iter_shard(worker, task, lambda: False):
            if isinstance(event, ShardEnd):
                end = event
                break
            rows.append(event)
            if progress is not None:
                progress(len(rows), frames)
    finally:
        worker.close()
    if end is None or end.kind is not EndKind.COMPLETED:
        message = end.message if end is not None else "no result"
        raise CaptureError(
            f"{capture}: the inverse solve stopped after {len(rows)} of {frames} frames: {message}"
        )
    activations = np.array([np.asarray(r.activations, dtype=float) for r in rows])
    jaw = np.array([np.asarray(r.jaw, dtype=float) for r in rows])
    rms = np.array([np.nan if r.marker_rms_mm is None else r.marker_rms_mm for r in rows])
    status = [str(r.status) for r in rows]
    seconds = np.array([r.seconds for r in rows])
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.npz"
    np.savez_compressed(
        results,
        activations=activations,
        jaw=jaw,
        marker_rms_mm=rms,
        status=np.array(status),
        seconds=seconds,
        muscle_names=np.array(bundle.muscle_names),
    )
    converged = sum(s == "converged" for s in status)
    summary = {
        "capture": str(capture),
        "model": str(bundle.path),
        "model_sha256": bundle.sha256,
        "frames": frames,
        "converged": converged,
        "marker_rms_mm_median": float(np.nanmedian(rms)) if converged else None,
        "marker_rms_mm_p90": float(np.nanpercentile(rms, 90)) if converged else None,
        "median_frame_s": float(np.median(seconds)),
        "results": str(results),
    }
    plot = plot_inverse(
        out / "activations.png", activations, jaw, rms, bundle.muscle_names, title=capture.name
    )
    summary["plot"] = str(plot)
    (out / "results.json").write_text(json.dumps(summary, indent=1))
    return InverseRun(
        frames, converged, rms, activations, jaw, bundle.muscle_names, seconds, results, plot
    )


def plot_inverse(
    path: Path,
    activations: FloatArray,
    jaw: FloatArray,
    rms: FloatArray,
    muscle_names: list[str],
    title: str,
    top: int = 10,
) -> Path:
    """Activation curves of the most active muscles, the jaw opening and the residual."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        3, 1, figsize=(11, 8), sharex=True, gridspec_kw={"height_ratios": [3, 1, 1]}
    )
    order: list[int] = list(np.argsort(-activations.max(axis=0))[:top]) if len(activations) else []
    for k in order:
        axes[0].plot(activations[:, k], label=muscle_names[k], lw=1.3)
    axes[0].set_ylabel("activation")
    axes[0].set_ylim(0, 1)
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[1].plot(np.degrees(jaw[:, 0]), color="k")
    axes[1].set_ylabel("jaw opening (°)")
    axes[2].plot(rms, color="tab:red")
    axes[2].set_ylabel("marker RMS (mm)")
    axes[2].set_xlabel("frame")
    fig.suptitle(f"inverse: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
