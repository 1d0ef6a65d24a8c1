"""The generated face built into a model bundle: what the worker and the renders get."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from physeme.model.bench_build import measure_builds
from physeme.model.bundle import BundleError, read_bundle
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess

PHYSEME = Path(sys.executable).parent / "physeme"


@pytest.fixture(scope="module")
def face(generated_face_bundle: Path) -> tuple[Path, Path]:
    return generated_face_bundle.parent / "spec", generated_face_bundle


def test_bundle_has_every_muscle_and_marker(face: tuple[Path, Path]) -> None:
    spec_dir, bundle_dir = face
    spec = json.loads((spec_dir / "anatomy.json").read_text())
    model = read_bundle(bundle_dir)
    assert model.muscle_names == [m["name"] for m in spec["muscles"]]
    counts = np.bincount(model.tet_muscle[model.tet_muscle >= 0], minlength=39)
    assert counts.min() >= 20, dict(zip(model.muscle_names, counts, strict=True))
    assert model.marker_names == [m["name"] for m in spec["markers"]]
    # Embedded markers sit on the skin within ~2 mm of where the spec put them.
    wanted = np.array([m["position"] for m in spec["markers"]]) * 1e-3
    error = np.linalg.norm(model.marker_positions_m() - wanted, axis=1)
    assert error.max() < 2.5e-3
    assert model.marker_rigid.sum() == sum(m["rigid"] for m in spec["markers"])
    assert len(np.intersect1d(model.fixed_nodes, model.jaw_nodes)) == 0
    assert len(model.fixed_nodes) > 100 and len(model.jaw_nodes) > 100


def test_jaw_nodes_are_below_fixed_nodes(face: tuple[Path, Path]) -> None:
    model = read_bundle(face[1])
    # Mandible interface under the occlusal level, maxilla/cranium above it.
    assert np.median(model.nodes_m[model.jaw_nodes, 1]) < -0.02
    assert np.median(model.nodes_m[model.fixed_nodes, 1]) > 0.02


def test_model_info_reports_counts_and_renders(
    face: tuple[Path, Path], tmp_path: Path
) -> None:
    png = tmp_path / "render.png"
    result = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "info",
            str(face[1]),
            "--output",
            "json",
            "--render",
            str(png),
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    info = json.loads(result.stdout)
    for key in (
        "tets",
        "nodes",
        "muscles",
        "markers",
        "rigid_markers",
        "min_dihedral_deg",
        "max_dihedral_deg",
        "nonpositive_tets",
    ):
        assert key in info, key
    assert info["muscles"] == 39 and info["nonpositive_tets"] == 0
    assert png.stat().st_size > 50_000


def _info(bundle_dir: Path) -> dict:
    result = subprocess.run(
        [str(PHYSEME), "model", "info", str(bundle_dir), "--output", "json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(result.stdout)


def test_resolution_knob_holds_from_10k_tets(face: tuple[Path, Path], tmp_path: Path) -> None:
    # The fixture asked for 30k; 10k was out of reach before (the face's floor
    # was ~26k tets): both must land within 15% of the target. The 10k build
    # goes through the benchmark's own measurement.
    (row,) = measure_builds([10_000], tmp_path, seed=1)
    assert 0.85 <= row["ratio"] <= 1.15, row
    assert row["tets"] == len(read_bundle(tmp_path / "10000" / "bundle").tets)
    assert row["build_s"] > 0 and 10 < row["peak_mb"] < 2000, row
    assert 0 <= row["fraction_above_bound"] < 0.02 and row["min_dihedral_deg"] > 2.0, row
    fine = read_bundle(face[1])
    assert 25_500 <= len(fine.tets) <= 34_500, len(fine.tets)
    assert read_bundle(tmp_path / "10000" / "bundle").muscle_names == fine.muscle_names


def test_quality_bound_holds_but_for_a_few_tets(face: tuple[Path, Path]) -> None:
    info = _info(face[1])
    assert info["quality_bound"] == 1.5
    # Before the facet merging and the rounded rim corners: 6% of the tets above
    # the bound and a 2.8° minimum dihedral angle.
    assert info["tets_above_quality_bound"] < 0.005 * info["tets"], info
    assert info["min_dihedral_deg"] > 5.0, info
    assert info["nonpositive_tets"] == 0


def test_worker_loads_the_generated_model(face: tuple[Path, Path]) -> None:
    model = read_bundle(face[1])
    with WorkerProcess() as worker:
        loaded = worker.request(pb.LoadModel(path=str(face[1]))).model_loaded
    assert loaded.tets == len(model.tets)
    assert loaded.muscles == 39 and loaded.markers == len(model.marker_names)
    assert loaded.bundle_sha256 == model.sha256


def test_corrupt_bundle_is_a_clear_error(
    face: tuple[Path, Path], tmp_path: Path
) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    data = (face[1] / "model.pb").read_bytes()
    (broken / "model.pb").write_bytes(data[: len(data) // 3])
    (broken / "manifest.json").write_text((face[1] / "manifest.json").read_text())
    with pytest.raises(BundleError, match="does not match manifest"):
        read_bundle(broken)
    with pytest.raises(BundleError, match="cannot read"):
        read_bundle(tmp_path / "nowhere")
