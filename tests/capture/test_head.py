"""Head stabilization: a rigid head motion is removed from every marker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.capture import (
    CaptureError,
    MarkerTake,
    read_c3d,
    rigid_fit,
    stabilize_head,
)


def _random_rotations(rng: np.random.Generator, n: int, max_angle: float) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-max_angle, max_angle, size=n)
    k = np.zeros((n, 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    k -= np.swapaxes(k, 1, 2)
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    rotation: np.ndarray = np.eye(3) + s * k + (1 - c) * (k @ k)
    return rotation


def _move(positions: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    moved: np.ndarray = np.einsum("fij,fmj->fmi", rotation, positions) + translation[:, None]
    return moved


def test_rigid_fit_recovers_a_proper_rotation() -> None:
    rng = np.random.default_rng(0)
    source = rng.normal(scale=50.0, size=(8, 6, 3))
    rotation = _random_rotations(rng, 8, np.pi)
    translation = rng.normal(scale=100.0, size=(8, 3))
    r, t = rigid_fit(source, _move(source, rotation, translation), np.ones((8, 6)))
    np.testing.assert_allclose(r, rotation, atol=1e-10)
    np.testing.assert_allclose(t, translation, atol=1e-8)
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    # A mirrored target still gets a rotation, never a reflection.
    mirrored = source * np.array([1.0, 1.0, -1.0])
    r, _ = rigid_fit(source, mirrored, np.ones((8, 6)))
    np.testing.assert_allclose(np.linalg.det(r), 1.0)


def test_synthetic_head_motion_is_removed_below_0_05_mm() -> None:
    rng = np.random.default_rng(42)
    n_frames = 300
    t = np.arange(n_frames) / 120.0
    rigid = np.array([[-60.0, 80, 40], [60, 80, 40], [0, 95, 10], [-70, 40, -20], [70, 40, -20]])
    face = rng.uniform([-40, 70, -90], [40, 100, -30], size=(20, 3))
    # The face moves non-rigidly (speech) in the head frame; the rigid markers do not.
    face_motion = face[None] + 4.0 * np.sin(2 * np.pi * 3 * t)[:, None, None] * rng.normal(
        size=(1, 20, 3)
    )
    head_frame = np.concatenate([np.broadcast_to(rigid, (n_frames, 5, 3)), face_motion], axis=1)
    rotation = _random_rotations(rng, n_frames, 0.4)
    translation = rng.normal(scale=200.0, size=(n_frames, 3))
    # Frame 0 defines the head frame: leave it unmoved.
    rotation[0], translation[0] = np.eye(3), 0.0
    captured = _move(head_frame, rotation, translation)
    captured[10:20, 1] = np.nan  # one rigid marker hidden: 4 remain
    captured[30:35, 0:3] = np.nan  # three hidden: 2 remain -> not stabilizable
    captured[50, 7] = np.nan  # a face marker gap stays a gap
    names = tuple(f"rigid{i}" for i in range(5)) + tuple(f"face{i}" for i in range(20))
    take = MarkerTake(positions=captured, marker_names=names, rate_hz=120.0)

    result = stabilize_head(take, names[:5])
    assert result.transforms.shape == (n_frames, 4, 4)
    expected_valid = np.ones(n_frames, dtype=bool)
    expected_valid[30:35] = False
    np.testing.assert_array_equal(result.valid, expected_valid)
    assert np.isnan(result.transforms[30:35]).all()
    assert np.isnan(result.take.positions[30:35]).all()
    assert np.isnan(result.rms_mm[30:35]).all()

    ok = result.valid
    error = np.linalg.norm(result.take.positions[ok] - head_frame[ok], axis=2)
    assert np.nanmax(error) < 0.05
    assert np.isnan(result.take.positions[50, 7]).all()
    assert np.nanmax(result.rms_mm) < 1e-6
    # The head poses are the synthetic motion itself.
    poses = result.head_poses()
    np.testing.assert_allclose(poses[ok, :3, :3], rotation[ok], atol=1e-9)
    np.testing.assert_allclose(poses[ok, :3, 3], translation[ok], atol=1e-6)
    # By index, and with a given neutral, the answer is the same.
    by_index = stabilize_head(take, [0, 1, 2, 3, 4], reference=rigid)
    np.testing.assert_allclose(
        by_index.take.positions[ok], result.take.positions[ok], atol=1e-9, equal_nan=True
    )


def test_real_capture_stabilizes_the_same_after_an_extra_rigid_motion(mocap: Path) -> None:
    take = read_c3d(mocap / "read_NOTworking2.c3d")
    head = ["LFHD", "RFHD", "LBHD", "RBHD"]
    rng = np.random.default_rng(5)
    rotation = _random_rotations(rng, take.n_frames, 0.5)
    translation = rng.normal(scale=300.0, size=(take.n_frames, 3))
    moved = MarkerTake(
        positions=_move(take.positions, rotation, translation),
        marker_names=take.marker_names,
        rate_hz=take.rate_hz,
    )
    reference = take.positions[0, take.marker_index(head)]
    a = stabilize_head(take, head, reference=reference)
    b = stabilize_head(moved, head, reference=reference)
    assert a.valid.all()
    np.testing.assert_allclose(b.take.positions, a.take.positions, atol=0.05, equal_nan=True)
    # Real head markers are nearly, not exactly, rigid.
    assert 0 < np.median(a.rms_mm) < 5.0


def test_bad_requests(small_take: MarkerTake) -> None:
    with pytest.raises(CaptureError, match=r"has no rigid markers named \['nose'\]"):
        stabilize_head(small_take, ["a", "c:upper lip", "nose"])
    with pytest.raises(CaptureError, match="at least 3 distinct rigid markers"):
        stabilize_head(small_take, ["a", "e"])
    with pytest.raises(CaptureError, match="reference frame 4 does not show all rigid markers"):
        stabilize_head(small_take, ["a", "b", "c:upper lip"], reference_frame=4)
    with pytest.raises(CaptureError, match="outside 0..4"):
        stabilize_head(small_take, [0, 1, 7])
    result = stabilize_head(small_take, ["a", "b", "c:upper lip"])
    # Frames 3..6 miss b and frame 39 misses a: 2 rigid markers left in each.
    np.testing.assert_array_equal(np.flatnonzero(~result.valid), [3, 4, 5, 6, 39])
