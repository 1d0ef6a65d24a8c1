"""TRC and CSV: write/read round trips, and rejection of files that disagree with themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.capture import (
    CaptureError,
    MarkerTake,
    read_c3d,
    read_csv,
    read_markers,
    read_trc,
    write_csv,
    write_trc,
)


def _same(a: MarkerTake, b: MarkerTake, atol: float = 1e-6) -> None:
    assert a.marker_names == b.marker_names
    assert a.rate_hz == pytest.approx(b.rate_hz)
    assert a.first_frame == b.first_frame
    np.testing.assert_array_equal(a.visible(), b.visible())
    np.testing.assert_allclose(a.positions, b.positions, atol=atol, equal_nan=True)


def test_trc_round_trip_with_missing_markers(small_take: MarkerTake, tmp_path: Path) -> None:
    path = write_trc(small_take, tmp_path / "take.trc")
    lines = path.read_text().splitlines()
    assert lines[0].startswith("PathFileType\t4\t(X/Y/Z)\ttake.trc")
    assert lines[1].split("\t") == [
        "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
        "OrigDataStartFrame", "OrigNumFrames",
    ]  # fmt: skip
    assert lines[3].startswith("Frame#\tTime\ta\t\t\tb\t\t\tc:upper lip")
    back = read_trc(path)
    _same(small_take, back)
    assert back.source == path


def test_trc_round_trip_of_a_vendor_take(mocap: Path, tmp_path: Path) -> None:
    take = read_c3d(mocap / "Vicon.c3d")
    back = read_markers(write_trc(take, tmp_path / "vicon.trc"))
    _same(take, back)


def test_trc_in_metres_and_nan_cells(tmp_path: Path) -> None:
    path = tmp_path / "m.trc"
    path.write_text(
        "PathFileType\t4\t(X/Y/Z)\tm.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\t"
        "OrigNumFrames\n"
        "60\t60\t2\t2\tm\t60\t1\t2\n"
        "Frame#\tTime\tA\t\t\tB\t\t\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
        "\n"
        "1\t0\t0.1\t0.2\t0.3\tNaN\tNaN\tNaN\n"
        "2\t0.0166667\t0.1\t0.2\t0.301\t1\t2\t3\n"
    )
    take = read_trc(path)
    assert take.source_units == "m" and take.rate_hz == 60.0
    np.testing.assert_allclose(take.positions[1], [[100, 200, 301], [1000, 2000, 3000]])
    assert np.isnan(take.positions[0, 1]).all()


def _trc_with(tmp_path: Path, rows: list[str], num_frames: int = 2, names: str = "A") -> Path:
    path = tmp_path / "bad.trc"
    n_markers = len(names.split())
    name_cells = "\t".join(f"{n}\t\t" for n in names.split())
    path.write_text(
        "PathFileType\t4\t(X/Y/Z)\tbad.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
        f"100\t100\t{num_frames}\t1\tmm\n"
        f"Frame#\tTime\t{name_cells}\n"
        + "\t\t"
        + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, n_markers + 1))
        + "\n\n"
        + "\n".join(rows)
        + "\n"
    )
    return path


@pytest.mark.parametrize(
    ("rows", "num_frames", "names", "message"),
    [
        (["1\t0\t1\t2\t3", "2\t0.01\t1\t2"], 2, "A", "line 8 has 4 cells, expected 5"),
        (["1\t0\t1\t2\t3", "2\t0.01\t1\t2\t3\t4"], 2, "A", "line 8 has 6 cells, expected 5"),
        (["1\t0\t1\t2\t3"], 2, "A", "1 data rows but NumFrames is 2"),
        (["1\t0\t1\t2\t3", "2\t0.01\t1\t2\t3", "3\t0.02\t1\t2\t3"], 2, "A", "3 data rows"),
        (["1\t0\t1\t2\t3", "2\t0.01\t1\tx\t3"], 2, "A", "line 8, cell 4: 'x' is not a number"),
        (["1\t0\t1\t2\t3", "2\t0.01\t1\t\t3"], 2, "A", "some coordinates missing"),
        (["1\t0\t1\t2\t3\t1\t2\t3"], 1, "A B", "names 2 markers but NumMarkers is 1"),
        ([], 0, "A", "unusable values (DataRate 100.0, NumFrames 0"),
    ],
)
def test_inconsistent_trc_is_rejected(
    tmp_path: Path, rows: list[str], num_frames: int, names: str, message: str
) -> None:
    path = _trc_with(tmp_path, rows, num_frames, names)
    with pytest.raises(CaptureError) as info:
        read_trc(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_not_a_trc_file(tmp_path: Path) -> None:
    path = tmp_path / "x.trc"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CaptureError, match="not a text file"):
        read_trc(path)
    path.write_text("hello\n")
    with pytest.raises(CaptureError, match="not a TRC file"):
        read_trc(path)
    with pytest.raises(CaptureError, match="absent.trc: no such file"):
        read_trc(tmp_path / "absent.trc")


def test_csv_round_trip(small_take: MarkerTake, tmp_path: Path) -> None:
    path = write_csv(small_take, tmp_path / "take.csv")
    header = path.read_text().splitlines()[0]
    assert header.startswith("frame,time,a_x,a_y,a_z,b_x,b_y,b_z,c:upper lip_x")
    back = read_csv(path)
    _same(small_take, back)
    assert back.rate_hz == 120.0
    assert back.marker_names[3] == "d_x"  # names may contain underscores


def test_csv_in_metres_with_given_rate(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("frame,time,A_x,A_y,A_z\n1,0.0,0.001,0.002,\n")
    with pytest.raises(CaptureError, match="fewer than 2 rows; give the rate"):
        read_csv(path)
    path.write_text("frame,time,A_x,A_y,A_z\n1,0.0,0.001,0.002,0.003\n")
    take = read_csv(path, rate_hz=50.0, units="m")
    np.testing.assert_allclose(take.positions[0, 0], [1.0, 2.0, 3.0])
    assert take.source_units == "m"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("frame,t,A_x,A_y,A_z\n", "header must be frame,time"),
        ("frame,time,A_x,A_z,A_y\n", "are not <name>_x,_y,_z"),
        ("frame,time,A_x,A_y,A_z\n1,0,1,2,3\n2,0.1,1,2\n", "row 3 has 4 columns"),
        ("frame,time,A_x,A_y,A_z\n1,0,1,2,3\n2,0.1,1,2,abc\n", "row 3: 'abc' is not a number"),
        ("frame,time,A_x,A_y,A_z\n1,0,1,2,3\n2,0.1,1,-inf,3\n", "row 3: '-inf' is infinite"),
        ("frame,time,A_x,A_y,A_z\n1,0,1,2,3\n2,0.1,1,2,3\n3,0.3,1,2,3\n", "uniform steps"),
        ("", "is empty"),
        ("frame,time,A_x,A_y,A_z\n\n", "has no data rows"),
    ],
)
def test_malformed_csv_is_rejected(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(CaptureError) as info:
        read_csv(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


def test_csv_blank_lines_are_skipped_and_blank_cells_are_missing(tmp_path: Path) -> None:
    path = tmp_path / "gaps.csv"
    path.write_text("frame,time,A_x,A_y,A_z\n1,0,,,\n\n2,0.5, , ,\n3,1.0,1,2,3\n")
    take = read_csv(path)
    assert take.rate_hz == 2.0 and take.n_frames == 3
    np.testing.assert_array_equal(take.visible()[:, 0], [False, False, True])


def test_read_markers_rejects_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match=r"unknown marker file type '\.bvh'"):
        read_markers(tmp_path / "take.bvh")
