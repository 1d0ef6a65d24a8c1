"""Column types shared by the store's tables, and the array encoding of frame results."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import DateTime
from sqlalchemy.engine import Dialect
from sqlalchemy.types import TypeDecorator


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend.

    PostgreSQL stores ``timestamp with time zone``; SQLite has no time zones, so the value
    is stored as naive UTC and comes back marked UTC. Naive datetimes are refused on the
    way in (a programmer error: the store never guesses a time zone).
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Checks the value is aware and converts it to UTC (naive UTC for SQLite)."""
        if value is None:
            return None
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"naive datetime {value!r}: the store takes timezone-aware values")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Marks the value UTC (SQLite) or converts it to UTC (PostgreSQL)."""
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


#: dtype of ``FrameResult.activations``: float32, little-endian.
ACTIVATIONS_DTYPE = np.dtype("<f4")
#: dtype of ``FrameResult.jaw`` and ``FrameResult.head_pose``: float64, little-endian.
POSE_DTYPE = np.dtype("<f8")


def encode_array(
    values: npt.ArrayLike, dtype: np.dtype[Any], shape: tuple[int, ...] | None, what: str
) -> bytes:
    """Packs values as raw little-endian bytes of ``dtype``, row-major.

    Args:
        values: Anything numpy turns into an array.
        dtype: The stored dtype (:data:`ACTIVATIONS_DTYPE` or :data:`POSE_DTYPE`).
        shape: Required shape, or None for any 1-D array.
        what: The field's name, for the error message.

    Raises:
        ValueError: The shape is wrong or a value is not finite.
    """
    array = np.asarray(values, dtype=dtype)
    if shape is None:
        if array.ndim != 1:
            raise ValueError(f"{what}: expected a 1-D array, got shape {array.shape}")
    elif array.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what}: values must be finite")
    return np.ascontiguousarray(array).tobytes()


def decode_array(
    data: bytes, dtype: np.dtype[Any], shape: Sequence[int] | None = None
) -> npt.NDArray[Any]:
    """Unpacks bytes written by :func:`encode_array` (a read-only-safe copy)."""
    array = np.frombuffer(data, dtype=dtype).copy()
    return array.reshape(tuple(shape)) if shape is not None else array
