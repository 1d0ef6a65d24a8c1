"""C3D marker import (through ezc3d), with the checks ezc3d leaves to its caller.

ezc3d reads what it can: a file cut short comes back with fewer frames, and it then
rewrites POINT:FRAMES and the header to the count it read. So the frame count the file
*declares* is read here straight from its parameter section. A file with fewer frames
than declared is rejected as truncated when its data ends inside a frame (what a cut-off
copy looks like). When it ends exactly on a frame boundary, as the Optotrak sample file
does (it declares 1149 frames and holds 29 complete ones), the complete frames are read
and a warning is logged.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
from pathlib import Path

import ezc3d  # type: ignore[import-untyped]
import numpy as np

from physeme.capture.axes import canonical_unit, mm_per_unit
from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake

_log = logging.getLogger(__name__)

_BLOCK = 512
#: Bytes that always hold the header and the whole parameter section: the section starts
#: at block ≤ 255 and has ≤ 255 blocks (both counts are one byte).
_PREFIX_BYTES = 512 * _BLOCK
_INTEL, _DEC, _MIPS = 84, 85, 86


def read_c3d(path: Path | str) -> MarkerTake:
    """Reads the 3-D marker points of a C3D file.

    Missing samples (negative residual, which ezc3d and the C3D standard use for
    "not seen") become NaN. Positions are converted from POINT:UNITS to millimetres;
    axes are the file's (convert with :func:`physeme.capture.axes.to_model_axes`).

    Args:
        path: The .c3d file.

    Returns:
        The take; ``first_frame`` is the header's first frame number.

    Raises:
        CaptureError: The file is missing, not C3D, cut short, has no marker points or
            frames, or has a rate or unit that cannot be used.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    size = path.stat().st_size
    with path.open("rb") as stream:
        prefix = stream.read(_PREFIX_BYTES)
    try:
        declared = _declared_layout(prefix)
    except (struct.error, IndexError, ValueError) as err:
        raise CaptureError.in_file(path, f"not a readable C3D file ({err})") from None
    # Checked before ezc3d runs: it aborts the process on some damaged point-less files.
    if declared.points == 0:
        raise CaptureError.in_file(path, "has no 3-D marker points (POINT:USED is 0)")
    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except (OSError, RuntimeError, ValueError, IndexError) as err:
        raise CaptureError.in_file(path, f"not a readable C3D file ({_reason(err)})") from None

    point = c3d["parameters"]["POINT"]
    labels = [str(s).strip() for s in _labels(point)]
    points = np.asarray(c3d["data"]["points"], dtype=np.float64)  # 4 × markers × frames
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=np.float64)
    n_markers, n_frames = points.shape[1], points.shape[2]
    if n_markers == 0:
        raise CaptureError.in_file(path, "has no 3-D marker points (POINT:USED is 0)")
    if n_frames == 0:
        raise CaptureError.in_file(path, "has no frames of marker data")
    if n_frames < declared.frames:
        # Bytes past the last complete frame: a cut inside a frame leaves some behind.
        scale_sign = float(np.asarray(point["SCALE"]["value"]).ravel()[0])
        word = 4 if scale_sign < 0 else 2
        analogs = c3d["header"]["analogs"]
        per_frame = (
            round(analogs["frame_rate"] / c3d["header"]["points"]["frame_rate"])
            if analogs["size"]
            else 0
        )
        frame_bytes = (n_markers * 4 + analogs["size"] * per_frame) * word
        leftover = size - declared.data_start - n_frames * frame_bytes
        if leftover != 0:
            raise CaptureError.in_file(
                path,
                f"is truncated: it declares {declared.frames} frames but holds "
                f"{n_frames} complete ones and part of another",
            )
        _log.warning(
            "%s declares %d frames but holds %d complete ones; reading those",
            path,
            declared.frames,
            n_frames,
        )
    if len(labels) < n_markers:
        labels += [f"point{i + 1}" for i in range(len(labels), n_markers)]
    labels = [name or f"point{i + 1}" for i, name in enumerate(labels[:n_markers])]
    if len(set(labels)) != n_markers:
        duplicates = sorted({name for name in labels if labels.count(name) > 1})
        raise CaptureError.in_file(path, f"has duplicate marker labels {duplicates}")

    rate = float(np.asarray(point["RATE"]["value"]).ravel()[0])
    if not (np.isfinite(rate) and rate > 0):
        raise CaptureError.in_file(path, f"has an unusable POINT:RATE {rate}")
    units = {str(u).strip() for u in np.asarray(point.get("UNITS", {}).get("value", ["mm"]))}
    units.discard("")
    if len(units) > 1:
        raise CaptureError.in_file(path, f"mixes length units {sorted(units)} in POINT:UNITS")
    unit = units.pop() if units else "mm"
    try:
        scale = mm_per_unit(unit)
    except ValueError:
        raise CaptureError.in_file(path, f"has unknown POINT:UNITS {unit!r}") from None

    xyz = np.transpose(points[:3], (2, 1, 0)) * scale  # frames × markers × 3
    missing = (residuals[0].T < 0) | np.isnan(xyz).any(axis=2)
    xyz[missing] = np.nan
    if np.isinf(xyz).any():
        frame, marker = np.argwhere(np.isinf(xyz).any(axis=2))[0]
        raise CaptureError.in_file(
            path, f"marker {labels[marker]!r} has an infinite coordinate in frame {frame + 1}"
        )
    return MarkerTake(
        positions=xyz,
        marker_names=tuple(labels),
        rate_hz=rate,
        source=path,
        source_units=canonical_unit(unit),
        first_frame=int(c3d["header"]["points"]["first_frame"]) + 1,
    )


def _labels(point: dict[str, dict[str, object]]) -> list[str]:
    """POINT:LABELS followed by LABELS2, LABELS3, ... (files with more than 255 points)."""
    labels = [str(s) for s in np.asarray(point["LABELS"]["value"]).ravel()]
    i = 2
    while f"LABELS{i}" in point:
        labels += [str(s) for s in np.asarray(point[f"LABELS{i}"]["value"]).ravel()]
        i += 1
    return labels


@dataclasses.dataclass(frozen=True)
class _Declared:
    points: int  # 3-D points per frame
    frames: int  # point frames the file declares (0: none declared)
    data_start: int  # byte offset of the first data frame


def _declared_layout(data: bytes) -> _Declared:
    """What a C3D file declares about its data, from its first bytes (header, parameters).

    The frame count is POINT:LONG_FRAMES or POINT:FRAMES (what ezc3d trusts), else the
    header's first and last frame numbers; the data start is POINT:DATA_START, else the
    header's.
    """
    if len(data) < _BLOCK or data[1] != 0x50:
        raise ValueError("no C3D header")
    param_start = (data[0] - 1) * _BLOCK
    processor = data[param_start + 3]
    endian = ">" if processor == _MIPS else "<"
    (header_points,) = struct.unpack_from(endian + "H", data, 2)
    first, last, header_start = struct.unpack_from(endian + "HHxxxxxxH", data, 6)

    params = _point_parameters(data, param_start, endian, processor)
    frames = max(0, last - first + 1)
    for name in ("FRAMES", "LONG_FRAMES"):
        if params.get(name, 0) > 0:
            frames = params[name]
    start_block = params.get("DATA_START", 0) or header_start
    points = params.get("USED", header_points)
    return _Declared(points=points, frames=frames, data_start=(start_block - 1) * _BLOCK)


def _point_parameters(data: bytes, start: int, endian: str, processor: int) -> dict[str, int]:
    """The integer value of each scalar parameter in the POINT group (walks the records)."""
    groups: dict[int, str] = {}
    scalars: list[tuple[int, str, int]] = []
    pos = start + 4
    end = min(len(data), start + data[start + 2] * _BLOCK) if data[start + 2] else len(data)
    while pos + 2 <= end:
        n_chars = abs(struct.unpack_from("b", data, pos)[0])
        ident = struct.unpack_from("b", data, pos + 1)[0]
        if n_chars == 0:
            break
        name = data[pos + 2 : pos + 2 + n_chars].decode("ascii", "replace").upper()
        link = pos + 2 + n_chars
        (offset,) = struct.unpack_from(endian + "h", data, link)
        if ident < 0:
            groups[-ident] = name
        else:
            value = _scalar(data, link + 2, endian, processor)
            if value is not None:
                scalars.append((ident, name, value))
        if offset <= 0:
            break
        pos = link + offset
    point_ids = {gid for gid, gname in groups.items() if gname == "POINT"}
    return {name: value for gid, name, value in scalars if gid in point_ids}


def _scalar(data: bytes, pos: int, endian: str, processor: int) -> int | None:
    """A parameter's single numeric value as an int (None for text or arrays)."""
    kind = struct.unpack_from("b", data, pos)[0]
    n_dims = data[pos + 1]
    dims = data[pos + 2 : pos + 2 + n_dims]
    if any(d != 1 for d in dims):
        return None
    at = pos + 2 + n_dims
    if kind == 1:
        return int(data[at])
    if kind == 2:
        # Frame counts above 32767 are stored as int16 and wrap; read them unsigned.
        return int(struct.unpack_from(endian + "H", data, at)[0])
    if kind == 4:
        raw = data[at : at + 4]
        if processor == _DEC:
            value = struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
        else:
            value = struct.unpack(endian + "f", raw)[0]
        return round(value) if np.isfinite(value) else None
    return None


def _reason(err: Exception) -> str:
    """ezc3d's message without its stream-state suffix and its advice about its options."""
    text = str(err).replace(": iostream error", "").split(". If you want to ignore")[0]
    return text.strip().rstrip(".") or type(err).__name__


def write_c3d(take: MarkerTake, path: Path | str) -> Path:
    """Writes a take's markers as a C3D file (millimetres, POINT:RATE = the take's rate).

    Missing samples (NaN) are written the C3D way, with a residual of −1, so
    :func:`read_c3d` (and other readers) give them back as missing.

    Returns:
        The path written.
    """
    path = Path(path)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(take.rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(take.marker_names)
    points = np.ones((4, take.n_markers, take.n_frames))
    points[:3] = take.positions.transpose(2, 1, 0)
    c3d["data"]["points"] = points
    c3d.add_parameter("POINT", "UNITS", ["mm"])
    path.parent.mkdir(parents=True, exist_ok=True)
    c3d.write(str(path))
    return path
