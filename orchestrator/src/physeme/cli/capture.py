"""``physeme capture ...``: inspect marker captures (C3D, TRC, CSV)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from physeme.capture.axes import AxisMap
from physeme.capture.readers import read_markers
from physeme.capture.summary import summarize
from physeme.cli.common import OutputFormat, console, print_json

app = typer.Typer(help="Inspect motion-capture takes: marker files (C3D, TRC, CSV).")


@app.callback()
def capture() -> None:
    """Inspect motion-capture takes: marker files (C3D, TRC, CSV)."""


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
