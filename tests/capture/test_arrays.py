"""Content-addressed .npz files of a take's arrays."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from physeme.capture import (
    CaptureError,
    MarkerTake,
    read_take_arrays,
    write_take_arrays,
)


def test_same_take_same_name_and_round_trip(small_take: MarkerTake, tmp_path: Path) -> None:
    transforms = np.tile(np.eye(4), (small_take.n_frames, 1, 1))
    first = write_take_arrays(small_take, tmp_path / "a", head_transforms=transforms)
    second = write_take_arrays(small_take, tmp_path / "b", head_transforms=transforms)
    assert first.sha256 == second.sha256
    assert first.path.name == f"{first.sha256}.npz"
    assert hashlib.sha256(first.path.read_bytes()).hexdigest() == first.sha256
    assert first.size_bytes == first.path.stat().st_size
    again = write_take_arrays(small_take, tmp_path / "a", head_transforms=transforms)
    assert again == first
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [first.path.name]

    take, stored_transforms = read_take_arrays(first.path)
    assert take.marker_names == small_take.marker_names
    assert take.rate_hz == small_take.rate_hz and take.first_frame == small_take.first_frame
    np.testing.assert_array_equal(take.positions, small_take.positions)
    assert stored_transforms is not None
    np.testing.assert_array_equal(stored_transforms, transforms)
    # Standard numpy can read it too.
    with np.load(first.path) as npz:
        assert npz["positions"].shape == (40, 5, 3)


def test_different_content_different_name(small_take: MarkerTake, tmp_path: Path) -> None:
    a = write_take_arrays(small_take, tmp_path)
    shifted = MarkerTake(
        positions=small_take.positions + 1e-9,
        marker_names=small_take.marker_names,
        rate_hz=small_take.rate_hz,
        first_frame=small_take.first_frame,
    )
    assert write_take_arrays(shifted, tmp_path).sha256 != a.sha256
    assert read_take_arrays(a.path)[1] is None


def test_corrupt_file_is_detected(small_take: MarkerTake, tmp_path: Path) -> None:
    stored = write_take_arrays(small_take, tmp_path)
    data = bytearray(stored.path.read_bytes())
    data[-100] ^= 0xFF
    stored.path.write_bytes(bytes(data))
    with pytest.raises(CaptureError, match="does not match its SHA-256 name"):
        read_take_arrays(stored.path)
