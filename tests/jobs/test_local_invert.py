"""``physeme invert`` on one machine: a C3D in, activations, residuals and a plot out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from physeme.capture.arrays import read_take_arrays
from physeme.capture.c3d import write_c3d
from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake
from physeme.jobs.local import invert_capture

from .conftest import Capture, TinyModel, truth_sequence

PHYSEME = Path(sys.executable).parent / "physeme"


@pytest.fixture(scope="module")
def capture_c3d(
    tiny_capture: Capture, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    take, _ = read_take_arrays(tiny_capture.path)
    return write_c3d(take, tmp_path_factory.mktemp("c3d") / "take.c3d")


def test_invert_recovers_the_simulated_activations(
    tiny_model: TinyModel, tiny_capture: Capture, capture_c3d: Path, tmp_path: Path
) -> None:
    run = invert_capture(
        capture_c3d, tiny_model.path, tmp_path / "out", {"max_lm_iterations": 50}
    )
    assert run.frames == tiny_capture.frames and run.converged == run.frames
    truth, jaw = truth_sequence(tiny_capture.frames)
    # The capture is noise-free markers of the same model: near-exact recovery.
    assert np.nanmax(run.marker_rms_mm) < 0.05
    assert np.abs(run.activations - truth).max() < 0.03
    assert np.abs(run.jaw[:, 0] - jaw[:, 0]).max() < 0.01
    summary = json.loads((tmp_path / "out" / "results.json").read_text())
    assert summary["converged"] == run.frames
    assert run.plot_path.stat().st_size > 20_000


def test_cli_writes_results_and_plot(
    tiny_model: TinyModel, capture_c3d: Path, tmp_path: Path
) -> None:
    result = subprocess.run(
        [
            str(PHYSEME),
            "invert",
            str(capture_c3d),
            "--model",
            str(tiny_model.path),
            "--out",
            str(tmp_path / "cli"),
            "--output",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    summary = json.loads(result.stdout)
    assert summary["converged"] == summary["frames"] > 0
    assert Path(summary["plot"]).is_file() and Path(summary["results"]).is_file()


def test_capture_with_foreign_marker_names_is_a_clear_error(
    tiny_model: TinyModel, tmp_path: Path
) -> None:
    take = MarkerTake(
        positions=np.zeros((3, 2, 3)), marker_names=("LASI", "RASI"), rate_hz=100.0
    )
    path = write_c3d(take, tmp_path / "body.c3d")
    with pytest.raises(CaptureError, match="none of its markers"):
        invert_capture(path, tiny_model.path, tmp_path / "out")
