"""``physeme invert CAPTURE --model BUNDLE``: solve a capture on this machine."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from physeme.api.schemas import JacobianPolicy
from physeme.cli.common import OutputFormat, console, print_json, progress_bar

app = typer.Typer(help="Solve a capture for muscle activations and jaw pose on this machine.")


@app.command("invert")
def invert_command(
    capture: Annotated[Path, typer.Argument(help="Marker file (C3D, TRC or CSV).")],
    model: Annotated[Path, typer.Option(help="Model bundle whose marker names the capture uses.")],
    out: Annotated[
        Path | None, typer.Option(help="Output directory (default: CAPTURE.inverse/).")
    ] = None,
    stride: Annotated[int, typer.Option(min=1, help="Solve every N-th frame only.")] = 1,
    max_lm_iterations: Annotated[
        int, typer.Option(min=1, max=200, help="LM iterations per frame.")
    ] = 20,
    contact: Annotated[
        bool,
        typer.Option(
            help="Contact in the equilibrium: lip on lip and lips on the teeth (off: the "
            "flesh alone, faster; lips pressed together may then pass into each other)."
        ),
    ] = False,
    jacobian: Annotated[
        JacobianPolicy,
        typer.Option(
            help="How often the Jacobian gets fresh FEM sensitivities: reuse (carried over "
            "up to 4 frames; ~3x faster than exact at the same marker error), once (each "
            "frame's start) or exact (every accepted LM step)."
        ),
    ] = JacobianPolicy.REUSE,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Solve every frame of CAPTURE for the activations of MODEL's muscles and its jaw
    (warm-started frame to frame, one worker, no cluster): writes results.npz,
    results.json and activations.png (activation curves, jaw, marker residual)."""
    from physeme.jobs.local import invert_capture
    from physeme.jobs.tasks import inverse_settings

    destination = out or capture.with_suffix(".inverse")
    with progress_bar() as bar:
        task = bar.add_task("inverting", total=None)
        result = invert_capture(
            capture,
            model,
            destination,
            inverse_settings(
                {"max_lm_iterations": max_lm_iterations, "contact": contact, "jacobian": jacobian}
            ),
            progress=lambda done, total: bar.update(task, completed=done, total=total),
            stride=stride,
        )
    summary = {
        "frames": result.frames,
        "converged": result.converged,
        "marker_rms_mm_median": float(np.nanmedian(result.marker_rms_mm)),
        "median_frame_s": float(np.median(result.seconds_per_frame)),
        "results": str(result.results_path),
        "plot": str(result.plot_path),
    }
    if output is OutputFormat.json:
        print_json(summary)
        return
    console.print(
        f"{result.converged}/{result.frames} frames converged; marker RMS median "
        f"{summary['marker_rms_mm_median']:.3f} mm; {summary['median_frame_s']:.2f} s per frame; "
        f"results {result.results_path}, plot {result.plot_path}"
    )
