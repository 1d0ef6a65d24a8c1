"""Content-addressed storage of a take's arrays: ``<sha256>.npz``, for the capture store.

The file name is the SHA-256 of the file's bytes, and the bytes depend only on the
arrays (fixed member order, fixed zip timestamps, no compression), so the same take
always gives the same name and a stored file can be verified by hashing it.

Members: ``positions`` (frames × markers × 3, float64, mm, NaN = missing),
``marker_names`` (markers, unicode), ``rate_hz`` (0-d float64), ``first_frame``
(0-d int64), ``axes`` and ``source_units`` (0-d unicode) and, when given, ``head_transforms`` (frames × 4 × 4, float64).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake

_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclasses.dataclass(frozen=True)
class StoredArrays:
    """Where a take's arrays were written.

    Attributes:
        sha256: Hex digest of the file's bytes (also its name, without ``.npz``).
        path: The file.
        size_bytes: Its size.
    """

    sha256: str
    path: Path
    size_bytes: int


def take_npz_bytes(take: MarkerTake, head_transforms: NDArray[np.float64] | None = None) -> bytes:
    """The deterministic .npz encoding of a take's arrays (members in the module docstring)."""
    members: dict[str, NDArray[np.generic]] = {
        "positions": np.ascontiguousarray(take.positions, dtype="<f8"),
        "marker_names": np.array(take.marker_names, dtype=np.str_),
        "rate_hz": np.array(take.rate_hz, dtype="<f8"),
        "first_frame": np.array(take.first_frame, dtype="<i8"),
        "axes": np.array(take.axes, dtype=np.str_),
        "source_units": np.array(take.source_units, dtype=np.str_),
    }
    if head_transforms is not None:
        if head_transforms.shape != (take.n_frames, 4, 4):
            raise ValueError(f"head_transforms must be {take.n_frames} × 4 × 4")
        members["head_transforms"] = np.ascontiguousarray(head_transforms, dtype="<f8")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name, array in members.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.external_attr = 0o644 << 16
            with archive.open(info, "w") as member:
                np.lib.format.write_array(member, array, allow_pickle=False)
    return buffer.getvalue()


def write_take_arrays(
    take: MarkerTake,
    directory: Path | str,
    *,
    head_transforms: NDArray[np.float64] | None = None,
) -> StoredArrays:
    """Writes a take's arrays to ``directory/<sha256>.npz`` (atomically; kept if present).

    Args:
        take: The take.
        directory: Where content-addressed files live (created if missing).
        head_transforms: The take's head-stabilization transforms, frames × 4 × 4.

    Returns:
        The digest, path and size of the file.
    """
    data = take_npz_bytes(take, head_transforms)
    digest = hashlib.sha256(data).hexdigest()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{digest}.npz"
    if not (path.is_file() and path.stat().st_size == len(data)):
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as out:
                out.write(data)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return StoredArrays(sha256=digest, path=path, size_bytes=len(data))


def read_take_arrays(path: Path | str) -> tuple[MarkerTake, NDArray[np.float64] | None]:
    """Reads a file written by :func:`write_take_arrays`, verifying its hash.

    Returns:
        ``(take, head_transforms)``; the take's ``source`` is ``path``;
        ``head_transforms`` is None when none were stored.

    Raises:
        CaptureError: The file is missing, its bytes do not hash to its name, or it
            lacks the members.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != path.stem:
        raise CaptureError.in_file(path, "content does not match its SHA-256 name (corrupt?)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            take = MarkerTake(
                positions=npz["positions"],
                marker_names=tuple(str(n) for n in npz["marker_names"]),
                rate_hz=float(npz["rate_hz"]),
                first_frame=int(npz["first_frame"]),
                axes=str(npz["axes"]),
                source_units=str(npz["source_units"]),
                source=path,
            )
            transforms = npz["head_transforms"] if "head_transforms" in npz.files else None
    except (KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CaptureError.in_file(path, f"is not a take array file ({err})") from None
    return take, transforms
