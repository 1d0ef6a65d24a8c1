"""``physeme capture info`` through typer's test runner."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from physeme.capture import CaptureError
from physeme.cli.capture import app
from typer.testing import CliRunner

runner = CliRunner()


def test_info_json(mocap: Path) -> None:
    result = runner.invoke(app, ["info", str(mocap / "Vicon.c3d"), "--output", "json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["markers"] == 51
    assert info["frames"] == 580
    assert info["rate_hz"] == 100.0
    assert info["duration_s"] == pytest.approx(5.8)
    assert info["missing_fraction"] == pytest.approx(305 / (51 * 580))
    assert len(info["per_marker"]) == 51
    assert {"name", "missing_fraction", "jitter_mm"} <= set(info["per_marker"][0])
    assert 0 < info["jitter_mm_median"] < 10


def test_info_table_and_plot(mocap: Path, tmp_path: Path) -> None:
    png = tmp_path / "bts.png"
    result = runner.invoke(app, ["info", str(mocap / "BTS.c3d"), "--plot", str(png)])
    assert result.exit_code == 0, result.output
    assert "675 frames at 100 Hz" in result.stdout
    assert "r should" in result.stdout
    data = png.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(data) > 20_000


def test_info_axes_option(mocap: Path) -> None:
    result = runner.invoke(
        app, ["info", str(mocap / "Optotrak.c3d"), "--output", "json", "--axes", "x,z,-y"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["axes"] == "x,z,-y"
    bad = runner.invoke(app, ["info", str(mocap / "Optotrak.c3d"), "--axes", "x,y"])
    assert bad.exit_code == 2
    assert "must name each of x, y, z once" in bad.output


def test_bad_file_raises_the_one_line_capture_error(tmp_path: Path) -> None:
    # physeme.cli.main.main turns this into one line on stderr and exit code 1.
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(b"\x00" * 1000)
    result = runner.invoke(app, ["info", str(garbage)])
    assert isinstance(result.exception, CaptureError)
    assert str(result.exception).startswith(f"{garbage}: not a readable C3D file")
