"""C3D import: vendor files read with the right shapes; bad files are rejected cleanly."""

from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

import ezc3d  # type: ignore[import-untyped]
import numpy as np
import pytest
from physeme.capture import CaptureError, read_c3d

VENDOR_SHAPES = {
    # file: (markers, rate Hz, frames)
    "Vicon.c3d": (51, 100.0, 580),
    "Qualisys.c3d": (55, 200.0, 340),
    "BTS.c3d": (22, 100.0, 675),
    "Optotrak.c3d": (54, 30.0, 29),
    "read_NOTworking2.c3d": (23, 25.0, 670),
}


@pytest.mark.parametrize("name", sorted(VENDOR_SHAPES))
def test_vendor_file_reads_with_its_shape(mocap: Path, name: str) -> None:
    markers, rate, frames = VENDOR_SHAPES[name]
    take = read_c3d(mocap / name)
    assert take.positions.shape == (frames, markers, 3)
    assert take.positions.dtype == np.float64
    assert take.rate_hz == rate
    assert take.n_markers == len(take.marker_names) == len(set(take.marker_names))
    assert take.source_units == "mm"
    assert take.duration_s == pytest.approx(frames / rate)
    visible = take.visible()
    assert visible.any()
    # A sample is all-present or all-NaN, and the present ones are finite.
    assert np.isfinite(take.positions[visible]).all()
    assert np.isnan(take.positions[~visible]).all()


@pytest.mark.parametrize("name", ["Vicon.c3d", "BTS.c3d", "Optotrak.c3d"])
def test_negative_residual_samples_come_out_nan(mocap: Path, name: str) -> None:
    raw = ezc3d.c3d(str(mocap / name))
    residuals = raw["data"]["meta_points"]["residuals"][0].T  # frames × markers
    take = read_c3d(mocap / name)
    expected_missing = residuals < 0
    assert expected_missing.sum() > 0  # these vendor files do have gaps
    np.testing.assert_array_equal(~take.visible(), expected_missing)
    present = ~expected_missing
    np.testing.assert_allclose(
        take.positions[present], raw["data"]["points"][:3].transpose(2, 1, 0)[present]
    )


def test_vicon_missing_fractions(mocap: Path) -> None:
    take = read_c3d(mocap / "Vicon.c3d")
    assert take.missing_fraction() == pytest.approx(305 / (51 * 580))
    per_marker = take.missing_fraction_per_marker()
    assert per_marker.shape == (51,)
    assert per_marker.max() > 0 and per_marker.min() == 0
    assert take.first_frame == 1


def test_qualisys_first_frame_is_the_headers(mocap: Path) -> None:
    assert read_c3d(mocap / "Qualisys.c3d").first_frame == 705


def _write_c3d(path: Path, points: np.ndarray, labels: tuple[str, ...], unit: str) -> None:
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    homogeneous = np.ones((4, points.shape[1], points.shape[2]))
    homogeneous[:3] = points
    c3d["data"]["points"] = homogeneous
    c3d.add_parameter("POINT", "UNITS", [unit])
    c3d.write(str(path))


@pytest.mark.parametrize(("unit", "scale"), [("m", 1000.0), ("cm", 10.0), ("mm", 1.0)])
def test_units_are_converted_to_mm(tmp_path: Path, unit: str, scale: float) -> None:
    points = np.random.default_rng(1).uniform(-1, 1, size=(3, 2, 10))  # xyz × markers × frames
    points[:, 1, 4] = np.nan
    path = tmp_path / f"units_{unit}.c3d"
    _write_c3d(path, points, ("A", "B"), unit)
    take = read_c3d(path)
    assert take.source_units == unit
    expected = points.transpose(2, 1, 0) * scale
    np.testing.assert_allclose(take.positions, expected, rtol=1e-6)  # float32 in the file
    assert np.isnan(take.positions[4, 1]).all()


def test_unknown_unit_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "inches.c3d"
    _write_c3d(path, np.zeros((3, 1, 4)), ("A",), "in")
    with pytest.raises(CaptureError, match=r"inches\.c3d: has unknown POINT:UNITS 'in'"):
        read_c3d(path)


def _cut(src: Path, dst: Path, n_bytes: int) -> Path:
    dst.write_bytes(src.read_bytes()[:n_bytes])
    return dst


def _rejects(path: Path, pattern: str) -> str:
    with pytest.raises(CaptureError) as info:
        read_c3d(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert "\n" not in message
    assert pattern in message, message
    return message


def test_truncated_vendor_files_are_rejected(mocap: Path, tmp_path: Path) -> None:
    vicon = mocap / "Vicon.c3d"
    size = vicon.stat().st_size
    _rejects(_cut(vicon, tmp_path / "vicon60.c3d", int(0.6 * size)), "truncated")
    # Just past the first frame: ezc3d alone would return a 1-frame take.
    data_start = 28 * 512
    one = _cut(vicon, tmp_path / "vicon1.c3d", data_start + 3856 + 100)
    assert ezc3d.c3d(str(one))["data"]["points"].shape[2] == 1
    _rejects(one, "declares 580 frames but holds 1 complete")
    _rejects(_cut(vicon, tmp_path / "vicon0.c3d", data_start), "no frames")
    _rejects(_cut(vicon, tmp_path / "vicon_params.c3d", 2000), "not a readable C3D file")
    for name in ("Qualisys.c3d", "BTS.c3d", "read_NOTworking2.c3d"):
        src = mocap / name
        _rejects(_cut(src, tmp_path / name, int(0.7 * src.stat().st_size)), "truncated")


def test_cut_on_a_frame_boundary_reads_complete_frames_with_a_warning(
    mocap: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # The Optotrak sample has this layout (declares 1149 frames, holds 29 complete).
    vicon = _cut(mocap / "Vicon.c3d", tmp_path / "vicon100.c3d", 28 * 512 + 100 * 3856)
    with caplog.at_level(logging.WARNING, logger="physeme.capture.c3d"):
        take = read_c3d(vicon)
    assert take.n_frames == 100
    assert "declares 580 frames but holds 100" in caplog.text


def test_garbage_empty_and_missing_files_are_rejected(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(os.urandom(4096))
    _rejects(garbage, "not a readable C3D file")
    empty = tmp_path / "empty.c3d"
    empty.write_bytes(b"")
    _rejects(empty, "not a readable C3D file")
    _rejects(tmp_path / "absent.c3d", "no such file")
    header_only = tmp_path / "header.c3d"
    header_only.write_bytes(struct.pack("<BB", 2, 0x50) + bytes(510))
    _rejects(header_only, "not a readable C3D file")


def test_file_without_marker_points_is_rejected(mocap: Path, tmp_path: Path) -> None:
    _rejects(mocap / "C3DRotationExample.c3d", "has no 3-D marker points")
    # ezc3d aborts the process on this one when cut; the check must come first.
    src = mocap / "C3DRotationExample.c3d"
    _rejects(_cut(src, tmp_path / "rot.c3d", src.stat().st_size // 2), "no 3-D marker points")
