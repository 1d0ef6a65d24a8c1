"""TRC marker files in OpenSim's tab-separated layout: reader and writer.

The layout::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100  100  580  51  mm  100  1  580
    Frame#  Time  <name 1>  ""  ""  <name 2>  ...
    ""  ""  X1  Y1  Z1  X2  Y2  Z2  ...
    (an optional blank line)
    1  0.000  x  y  z  x  y  z  ...

Cells are separated by one tab. A missing sample is three empty (or NaN) cells. Every
data row has exactly 2 + 3 × NumMarkers cells and there are exactly NumFrames rows;
anything else is rejected, never guessed at.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physeme.capture._text import CellError, format_rows, parse_rows
from physeme.capture.axes import canonical_unit, mm_per_unit
from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake

_HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)


def read_trc(path: Path | str) -> MarkerTake:
    """Reads a TRC file (OpenSim layout, see the module docstring).

    Args:
        path: The .trc file.

    Returns:
        The take, positions converted from the file's Units to millimetres, the file's
        axes; ``first_frame`` is the first row's Frame# value.

    Raises:
        CaptureError: The file is missing, not text, or its header, names or rows are
            malformed or disagree with each other.
    """
    path = Path(path)
    lines = _read_lines(path)
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise CaptureError.in_file(path, "is not a TRC file (no PathFileType header line)")
    keys = lines[1].rstrip("\t").split("\t")
    values = lines[2].rstrip("\t").split("\t")
    header = dict(zip(keys, values))
    for key in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if key not in header:
            raise CaptureError.in_file(path, f"TRC header line 2 lacks {key}")
    try:
        rate = float(header["DataRate"])
        n_frames = int(header["NumFrames"])
        n_markers = int(header["NumMarkers"])
        scale = mm_per_unit(header["Units"])
    except ValueError as err:
        raise CaptureError.in_file(path, f"TRC header line 3 is malformed ({err})") from None
    if not (np.isfinite(rate) and rate > 0) or n_frames <= 0 or n_markers <= 0:
        raise CaptureError.in_file(
            path,
            f"TRC header has unusable values (DataRate {rate}, NumFrames {n_frames}, "
            f"NumMarkers {n_markers})",
        )

    name_cells = lines[3].rstrip("\r").split("\t")
    if name_cells[:2] != ["Frame#", "Time"]:
        raise CaptureError.in_file(path, "TRC line 4 must start with Frame# and Time")
    names = [cell.strip() for cell in name_cells[2::3] if cell.strip()]
    if len(names) != n_markers:
        raise CaptureError.in_file(
            path, f"TRC line 4 names {len(names)} markers but NumMarkers is {n_markers}"
        )
    if len(set(names)) != len(names):
        duplicates = sorted({n for n in names if names.count(n) > 1})
        raise CaptureError.in_file(path, f"TRC has duplicate marker names {duplicates}")

    rows = [(i + 6, line) for i, line in enumerate(lines[5:]) if line.strip()]
    if len(rows) != n_frames:
        raise CaptureError.in_file(
            path, f"TRC has {len(rows)} data rows but NumFrames is {n_frames}"
        )
    n_cells = 2 + 3 * n_markers
    for line_no, line in rows:
        if line.count("\t") != n_cells - 1:
            raise CaptureError.in_file(
                path,
                f"TRC line {line_no} has {line.count(chr(9)) + 1} cells, expected {n_cells} "
                f"(Frame#, Time and 3 × {n_markers} coordinates)",
            )
    try:
        table = parse_rows([line for _, line in rows], "\t", n_cells)
    except CellError as err:
        raise CaptureError.in_file(
            path,
            f"TRC line {rows[err.row][0]}, cell {err.column + 1}: {err.cell!r} {err.reason}",
        ) from None
    positions = table[:, 2:].reshape(n_frames, n_markers, 3) * scale
    partial = np.isnan(positions).any(axis=2) & ~np.isnan(positions).all(axis=2)
    if partial.any():
        frame, marker = np.argwhere(partial)[0]
        raise CaptureError.in_file(
            path,
            f"TRC line {rows[frame][0]}: marker {names[marker]!r} has some coordinates "
            "missing and some present",
        )
    first_frame = int(table[0, 0]) if np.isfinite(table[0, 0]) else 1
    return MarkerTake(
        positions=positions,
        marker_names=tuple(names),
        rate_hz=rate,
        source=path,
        source_units=canonical_unit(header["Units"]),
        first_frame=first_frame,
    )


def write_trc(take: MarkerTake, path: Path | str) -> Path:
    """Writes a take as a TRC file in millimetres (OpenSim layout; NaN → empty cells).

    Coordinates are written with 6 decimals (nanometre resolution), times with 6.

    Args:
        take: The take to write.
        path: The .trc file to create or replace.

    Returns:
        ``path``.
    """
    path = Path(path)
    n_frames, n_markers = take.n_frames, take.n_markers
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(_HEADER_KEYS),
        "\t".join(
            [
                f"{take.rate_hz:g}",
                f"{take.rate_hz:g}",
                str(n_frames),
                str(n_markers),
                "mm",
                f"{take.rate_hz:g}",
                str(take.first_frame),
                str(n_frames),
            ]
        ),
        "\t".join(["Frame#", "Time"] + [f"{name}\t\t" for name in take.marker_names]),
        "\t".join(["", ""] + [f"X{i}\tY{i}\tZ{i}" for i in range(1, n_markers + 1)]),
        "",
    ]
    times = take.times_s()
    coordinates = format_rows(take.positions.reshape(n_frames, 3 * n_markers), "\t", 6)
    body = [
        f"{take.first_frame + i}\t{times[i]:.6f}\t{cells}" for i, cells in enumerate(coordinates)
    ]
    path.write_text("\n".join(head + body) + "\n", encoding="utf-8")
    return path


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CaptureError.in_file(path, "is not a text file (not UTF-8)") from None
    return text.splitlines()
