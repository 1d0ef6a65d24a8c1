"""Marker CSV files in one simple layout: reader and writer.

The layout (comma-separated, one header row, millimetres unless told otherwise)::

    frame,time,<name>_x,<name>_y,<name>_z,<name>_x,...
    1,0.000000,12.5,-3.25,880.0,...

``frame`` is the frame number, ``time`` seconds (uniform steps: the rate is read from
them), then three columns per marker in x, y, z order. A missing sample is three empty
(or NaN) cells.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from physeme.capture._text import CellError, format_rows, parse_rows
from physeme.capture.axes import canonical_unit, mm_per_unit
from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake

#: Largest relative deviation of a time step from the mean step that still counts as uniform.
_UNIFORM_TOLERANCE = 1e-3


def read_csv(path: Path | str, *, rate_hz: float | None = None, units: str = "mm") -> MarkerTake:
    """Reads a marker CSV file (layout in the module docstring).

    Args:
        path: The .csv file.
        rate_hz: Frames per second; default: from the ``time`` column (needs ≥ 2 rows).
        units: Length unit of the coordinates ("mm", "cm" or "m").

    Returns:
        The take, millimetres, the file's axes; ``first_frame`` from the first row.

    Raises:
        CaptureError: The file is missing or malformed, its times are not uniform steps
            (or disagree with ``rate_hz``), or the rate cannot be determined.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CaptureError.in_file(path, "is not a text file (not UTF-8)") from None
    scale = mm_per_unit(units)
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise CaptureError.in_file(path, "is empty")
    header = [cell.strip() for cell in next(csv.reader([lines[0]]))]
    if header[:2] != ["frame", "time"] or (len(header) - 2) % 3 or len(header) == 2:
        raise CaptureError.in_file(
            path, "header must be frame,time,<name>_x,<name>_y,<name>_z,... (per marker)"
        )
    names: list[str] = []
    for k in range(2, len(header), 3):
        triple = header[k : k + 3]
        name = triple[0][:-2]
        if triple != [f"{name}_x", f"{name}_y", f"{name}_z"] or not name:
            raise CaptureError.in_file(
                path, f"header columns {k + 1}–{k + 3} {triple} are not <name>_x,_y,_z"
            )
        names.append(name)
    if len(set(names)) != len(names):
        duplicates = sorted({n for n in names if names.count(n) > 1})
        raise CaptureError.in_file(path, f"has duplicate marker names {duplicates}")

    rows = [(number, line) for number, line in enumerate(lines[1:], start=2) if line.strip()]
    for number, line in rows:
        if line.count(",") + 1 != len(header):
            raise CaptureError.in_file(
                path,
                f"row {number} has {line.count(',') + 1} columns, the header has {len(header)}",
            )
    if not rows:
        raise CaptureError.in_file(path, "has no data rows")
    try:
        data = parse_rows([line for _, line in rows], ",", len(header))
    except CellError as err:
        raise CaptureError.in_file(
            path, f"row {rows[err.row][0]}: {err.cell!r} {err.reason}"
        ) from None
    rate = _rate_from_times(path, data[:, 1], rate_hz)
    positions = data[:, 2:].reshape(len(data), len(names), 3) * scale
    partial = np.isnan(positions).any(axis=2) & ~np.isnan(positions).all(axis=2)
    if partial.any():
        frame, marker = np.argwhere(partial)[0]
        raise CaptureError.in_file(
            path,
            f"row {rows[frame][0]}: marker {names[marker]!r} has some coordinates missing and "
            "some present",
        )
    first_frame = int(data[0, 0]) if np.isfinite(data[0, 0]) else 1
    return MarkerTake(
        positions=positions,
        marker_names=tuple(names),
        rate_hz=rate,
        source=path,
        source_units=canonical_unit(units),
        first_frame=first_frame,
    )


def write_csv(take: MarkerTake, path: Path | str) -> Path:
    """Writes a take as a marker CSV file in millimetres (NaN → empty cells).

    Coordinates get 6 decimals, times 9 (the rate must survive the round trip).

    Args:
        take: The take to write.
        path: The .csv file to create or replace.

    Returns:
        ``path``.
    """
    path = Path(path)
    header = ["frame", "time"] + [f"{n}_{a}" for n in take.marker_names for a in "xyz"]
    times = take.times_s()
    coordinates = format_rows(take.positions.reshape(take.n_frames, 3 * take.n_markers), ",", 6)
    with path.open("w", encoding="utf-8", newline="") as out:
        csv.writer(out, lineterminator="\n").writerow(header)
        out.writelines(
            f"{take.first_frame + i},{times[i]:.9f},{cells}\n"
            for i, cells in enumerate(coordinates)
        )
    return path


def _rate_from_times(path: Path, times: NDArray[np.float64], rate_hz: float | None) -> float:
    """The frame rate the time column implies (to 0.001 Hz), checked against ``rate_hz``."""
    if np.isnan(times).any():
        raise CaptureError.in_file(path, "the time column has empty cells")
    steps = np.diff(times)
    if len(steps) == 0:
        if rate_hz is None:
            raise CaptureError.in_file(path, "has fewer than 2 rows; give the rate explicitly")
        return float(rate_hz)
    mean_step = float(steps.mean())
    if mean_step <= 0 or np.max(np.abs(steps - mean_step)) > _UNIFORM_TOLERANCE * mean_step:
        raise CaptureError.in_file(path, "the time column does not advance in uniform steps")
    measured = round((len(steps)) / float(times[-1] - times[0]), 3)
    if rate_hz is None:
        return measured
    if abs(measured - rate_hz) > _UNIFORM_TOLERANCE * rate_hz:
        raise CaptureError.in_file(
            path, f"times imply {measured:.6g} Hz but the rate given is {rate_hz:g} Hz"
        )
    return float(rate_hz)
