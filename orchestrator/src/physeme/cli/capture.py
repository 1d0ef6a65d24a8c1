"""``physeme capture ...``: inspect marker captures (C3D, TRC, CSV) and generate speech captures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer
from rich.table import Table

from physeme.capture.axes import AxisMap
from physeme.capture.errors import CaptureError
from physeme.capture.readers import read_markers
from physeme.capture.summary import summarize
from physeme.cli.common import (
    OutputFormat,
    StoreUrl,
    console,
    open_store,
    print_json,
    progress_bar,
)

app = typer.Typer(help="Inspect motion-capture takes (C3D, TRC, CSV) and generate speech captures.")


@app.callback()
def capture() -> None:
    """Inspect motion-capture takes (C3D, TRC, CSV) and generate speech captures."""


def _axis_map(spec: str) -> AxisMap:
    try:
        return AxisMap(spec)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None


@app.command("info")
def info_command(
    file: Annotated[Path, typer.Argument(help="Marker file: .c3d, .trc or .csv.")],
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
    plot: Annotated[
        Path | None,
        typer.Option(help="Also write a PNG: a few markers' x/y/z over time and a gap chart."),
    ] = None,
    axes: Annotated[
        str,
        typer.Option(help="Axis map from the file's axes to the model's, e.g. 'x,z,-y'."),
    ] = "x,y,z",
) -> None:
    """Frames, rate, markers, duration, missing samples and jitter of a marker file."""
    take = read_markers(file, axes=_axis_map(axes))
    summary = summarize(take)
    if plot is not None:
        from physeme.capture.plot import plot_take  # matplotlib: loaded only when asked for

        plot_take(take, plot)
    if output is OutputFormat.json:
        print_json(summary.model_dump(mode="json"))
        return
    console.print(
        f"[bold]{file}[/]: {summary.frames} frames at {summary.rate_hz:g} Hz "
        f"({summary.duration_s:.2f} s), {summary.markers} markers, file units "
        f"{summary.source_units}, axes {summary.axes}"
    )
    jitter = "n/a" if summary.jitter_mm_median is None else f"{summary.jitter_mm_median:.3f} mm"
    console.print(
        f"missing samples: {100 * summary.missing_fraction:.2f} %; median jitter {jitter}"
    )
    table = Table("marker", "missing %", "jitter (mm)")
    for marker in summary.per_marker:
        table.add_row(
            marker.name,
            f"{100 * marker.missing_fraction:.2f}",
            "n/a" if marker.jitter_mm is None else f"{marker.jitter_mm:.3f}",
        )
    console.print(table)
    if plot is not None:
        console.print(f"plot written to {plot}")


@app.command("generate")
def generate_command(
    out: Annotated[Path, typer.Argument(help="Directory for the generated capture.")],
    model: Annotated[
        Path,
        typer.Option(
            help="Model bundle to simulate on (finer than the "
            "inverse's model, to avoid inverse crime)."
        ),
    ],
    corpus: Annotated[str, typer.Option(help="demo (38 words x 2) or full (144 x 3).")] = "demo",
    max_takes: Annotated[
        int | None, typer.Option(min=1, help="Only the first N corpus takes.")
    ] = None,
    heldout: Annotated[bool, typer.Option(help="Also simulate the held-out words.")] = True,
    word: Annotated[
        list[str] | None,
        typer.Option(help="Only the corpus takes of this word (repeatable; default: all)."),
    ] = None,
    heldout_word: Annotated[
        list[str] | None,
        typer.Option(help="Only this held-out word (repeatable; default: all)."),
    ] = None,
    rate: Annotated[
        float, typer.Option(help="Capture rate, Hz: 120 or a divisor of it (60, 40, 30).")
    ] = 120.0,
    noise_mm: Annotated[
        float, typer.Option(min=0.0, max=5.0, help="Marker noise σ per axis, mm.")
    ] = 0.4,
    seed: Annotated[int, typer.Option(help="Seed of variation, head motion, noise, gaps.")] = 0,
) -> None:
    """Generate a speech capture: words spoken by espeak-ng (WAV + its phone timings),
    articulated as muscle activations with coarticulation, forward-simulated on MODEL,
    markers with rigid head motion, noise and occlusion gaps, written as real C3D files
    (+ WAV, transcript, TextGrid) with the ground truth kept in *.truth.npz."""

    from physeme.capture.generated import CaptureOptions, generate_capture

    if corpus not in ("demo", "full"):
        raise CaptureError(f"--corpus must be demo or full, not {corpus!r}")
    size: Literal["demo", "full"] = "full" if corpus == "full" else "demo"
    options = CaptureOptions(
        corpus_size=size,
        max_takes=max_takes,
        include_heldout=heldout,
        words=tuple(word) if word else None,
        heldout=tuple(heldout_word) if heldout_word else None,
        rate_hz=rate,
        noise_mm=noise_mm,
        seed=seed,
    )
    with progress_bar() as bar:
        task = bar.add_task("simulating", total=None)

        def report(name: str, done: int, total: int) -> None:
            bar.update(task, description=f"simulating {name}", completed=done, total=total)

        takes = generate_capture(out, model, options, progress=report)
    frames = sum(t.frames for t in takes)
    failed = sum(t.failed_frames for t in takes)
    console.print(f"wrote {len(takes)} takes ({frames} frames, {failed} not converged) to {out}")


@app.command("import")
def import_command(
    files: Annotated[
        list[Path], typer.Argument(help="Marker files of one session (C3D, TRC, CSV).")
    ],
    name: Annotated[
        str | None, typer.Option(help="Capture name (default: the first file's folder).")
    ] = None,
    labels: Annotated[
        Path | None,
        typer.Option(
            help="Folder of phone labels `<take>.TextGrid|json|lab` (default: beside each file).",
            file_okay=False,
        ),
    ] = None,
    store_url: StoreUrl = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Import takes into the capture store: each file is read and checked (a bad file is
    a one-line error and nothing is stored), its arrays written content-addressed under
    the store's data folder, and the capture and its takes recorded in the database with
    their phone labels (`<take>.TextGrid`, `.json` or `.lab` beside the file, or in --labels),
    which the physeme rebuild reads. Importing the same files again returns the existing
    capture."""
    from physeme.jobs.intake import import_capture_files
    from physeme.store import StoreSettings, make_session_factory

    engine = open_store(store_url)
    with make_session_factory(engine).begin() as session:
        imported = import_capture_files(
            session, files, StoreSettings().data_dir / "takes", name=name, labels=labels
        )
        capture, created, specs = imported.capture, imported.created, imported.takes
        capture_name = capture.name
        result = {
            "capture_id": capture.id,
            "name": capture.name,
            "created": created,
            "takes": [
                {
                    "name": s.name,
                    "frames": s.frame_count,
                    "markers": s.marker_count,
                    "sha256": s.content_hash,
                    "phones": None if s.phones is None else len(s.phones),
                }
                for s in specs
            ],
        }
    engine.dispose()
    if output is OutputFormat.json:
        print_json(result)
        return
    verb = "imported" if created else "already stored as"
    console.print(
        f"{verb} capture {result['capture_id']} ({capture_name}): {len(specs)} takes, "
        f"{sum(s.frame_count for s in specs)} frames"
    )
