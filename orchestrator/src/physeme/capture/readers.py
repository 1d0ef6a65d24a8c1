"""One entry point for marker files: the reader is chosen by the file's suffix."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from physeme.capture.axes import AxisMap, to_model_axes
from physeme.capture.c3d import read_c3d
from physeme.capture.csv_io import read_csv
from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake
from physeme.capture.trc import read_trc

#: Marker file suffixes (lower case) and their readers.
MARKER_READERS: dict[str, Callable[[Path], MarkerTake]] = {
    ".c3d": read_c3d,
    ".trc": read_trc,
    ".csv": read_csv,
}


def read_markers(path: Path | str, *, axes: AxisMap | None = None) -> MarkerTake:
    """Reads a C3D, TRC or CSV marker file and converts it to the model's axes.

    Args:
        path: The marker file; its suffix picks the reader.
        axes: From the file's axes to the model's (default: keep the file's).

    Returns:
        The take, millimetres.

    Raises:
        CaptureError: Unknown suffix, or the reader rejected the file.
    """
    path = Path(path)
    reader = MARKER_READERS.get(path.suffix.lower())
    if reader is None:
        known = ", ".join(MARKER_READERS)
        raise CaptureError.in_file(
            path, f"unknown marker file type {path.suffix!r} (known: {known})"
        )
    take = reader(path)
    return take if axes is None or axes.is_identity else to_model_axes(take, axes)
