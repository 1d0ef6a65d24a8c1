"""The model bundle across languages: physeme-model builds it, Python reads it.

A small anatomy spec is written here by hand (a thick box with a mouth slot,
the same shape as the C++ tests' spec but generated independently), built
with the real ``physeme-model`` binary, and its ``model.pb`` is read with the
generated ``physeme.v1.model_pb2`` classes. The counts must agree with
``physeme-model info --output json`` and the manifest, and the worker must
load the bundle.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from physeme.settings import WorkerSettings
from physeme.v1 import model_pb2
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess, WorkerRequestError

REPO_ROOT = Path(__file__).resolve().parents[2]
MODEL_BINARY = REPO_ROOT / "build" / "workers" / "physeme-model"

XS, YS, ZS = (0.0, 25.0, 55.0, 80.0), (0.0, 20.0), (0.0, 28.0, 32.0, 60.0)
SLOT = (1, 0, 1)  # the lattice cell left empty: the mouth


def _surface_obj() -> str:
    """Boundary quads of the solid lattice cells, outward, grouped by region."""
    solid = {
        (i, 0, k) for i, k in itertools.product(range(3), range(3)) if (i, 0, k) != SLOT
    }
    index: dict[tuple[int, int, int], int] = {}
    lines: list[str] = []
    groups: dict[str, list[str]] = {}

    def vertex(corner: tuple[int, int, int]) -> int:
        if corner not in index:
            index[corner] = len(index) + 1
            lines.append(f"v {XS[corner[0]]} {YS[corner[1]]} {ZS[corner[2]]}")
        return index[corner]

    for cell in sorted(solid):
        for axis, side in itertools.product(range(3), (0, 1)):
            neighbour = list(cell)
            neighbour[axis] += 1 if side else -1
            if tuple(neighbour) in solid:
                continue
            u, v = (axis + 1) % 3, (axis + 2) % 3
            quad = []
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                corner = list(cell)
                corner[axis] += side
                corner[u] += du
                corner[v] += dv
                quad.append(vertex((corner[0], corner[1], corner[2])))
            if not side:
                quad.reverse()
            if tuple(neighbour) == SLOT:
                region = "cavity"
            elif axis == 1 and side == 1:
                region = "bone_fixed" if cell[2] >= 1 else "bone_jaw"
            else:
                region = "skin"
            groups.setdefault(region, []).append("f " + " ".join(map(str, quad)))
    for region, faces in groups.items():
        lines.append(f"g {region}")
        lines.extend(faces)
    return "\n".join(lines) + "\n"


def _anatomy() -> dict[str, object]:
    tissue = {
        "mu10_pa": 2500,
        "mu01_pa": 1175,
        "kappa_pa": 25000,
        "density_kg_m3": 1040,
    }
    return {
        "format": "physeme-anatomy",
        "version": 1,
        "units": "mm",
        "surface": "surface.obj",
        "materials": {"fat": tissue, "muscle": {**tissue, "mu10_pa": 3000}},
        "default_material": "fat",
        "muscles": [
            {
                "name": "orbicularis_upper",
                "side": "center",
                "material": "muscle",
                "radius_mm": 4.0,
                "sigma_max_pa": 3e5,
                "fibers": [[[5, 10, 45], [40, 8, 46], [75, 10, 45]]],
            },
            {
                "name": "depressor_r",
                "side": "right",
                "material": "muscle",
                "radius_mm": 4.0,
                "sigma_max_pa": 3e5,
                "fibers": [[[15, 10, 5], [15, 10, 24]]],
            },
        ],
        "landmarks": {"stomion": [40, 0, 30]},
        "jaw": {
            "tmj_axis_point": [40, 40, 45],
            "tmj_axis_direction": [1, 0, 0],
            "slide_direction": [0, -1, 0],
            "condyle_left": [80, 40, 45],
            "condyle_right": [0, 40, 45],
            "opening_range_deg": [-2, 28],
            "slide_range_mm": [-1, 6],
        },
        "markers": [
            {"name": "lip", "position": [40, -0.5, 40]},
            {"name": "chin", "position": [40, -0.5, 8]},
            {"name": "brow", "position": [40, 10, 60.5], "rigid": True},
        ],
    }


def _write_spec(directory: Path, anatomy: dict[str, object] | None = None) -> Path:
    directory.mkdir(parents=True)
    (directory / "anatomy.json").write_text(json.dumps(anatomy or _anatomy(), indent=2))
    (directory / "surface.obj").write_text(_surface_obj())
    return directory


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(MODEL_BINARY), *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not MODEL_BINARY.is_file():
        pytest.fail(
            f"{MODEL_BINARY} is missing: build the workers first (deploy/setup.sh)"
        )
    root = tmp_path_factory.mktemp("model")
    spec = _write_spec(root / "spec")
    out = root / "bundle"
    result = _run("build", str(spec), str(out), "--tets", "3000", "--output", "json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["tets"] > 0
    return out


def _read(bundle_dir: Path) -> model_pb2.ModelBundle:
    bundle = model_pb2.ModelBundle()
    bundle.ParseFromString((bundle_dir / "model.pb").read_bytes())
    return bundle


def test_bundle_counts_agree_with_info_and_manifest(bundle_dir: Path) -> None:
    bundle = _read(bundle_dir)
    info_run = _run("info", str(bundle_dir), "--output", "json")
    assert info_run.returncode == 0, info_run.stderr
    info = json.loads(info_run.stdout)
    manifest = json.loads((bundle_dir / "manifest.json").read_text())
    digest = hashlib.sha256((bundle_dir / "model.pb").read_bytes()).hexdigest()

    assert bundle.format_version == model_pb2.BUNDLE_FORMAT_VERSION_CURRENT == 1
    assert manifest["model_pb_sha256"] == digest == info["sha256"]
    assert (
        manifest["files"]["skin.obj"]
        == hashlib.sha256((bundle_dir / "skin.obj").read_bytes()).hexdigest()
    )
    counts = {
        "nodes": len(bundle.nodes) // 3,
        "tets": len(bundle.tets) // 4,
        "muscles": len(bundle.muscles),
        "markers": len(bundle.markers),
        "rigid_markers": sum(m.rigid for m in bundle.markers),
        "fixed_nodes": len(bundle.fixed_nodes),
        "jaw_nodes": len(bundle.jaw_nodes),
        "slide_nodes": len(bundle.slide_nodes),
        "skin_triangles": len(bundle.skin_triangles) // 3,
    }
    for key, value in counts.items():
        assert info[key] == value, key
        assert manifest["counts"][key] == value, key
    assert counts["rigid_markers"] == 1
    assert info["tets_per_muscle"] == {m.name: m.tet_count for m in bundle.muscles}
    assert all(m.tet_count > 0 for m in bundle.muscles)
    assert info["nonpositive_tets"] == 0
    assert 0 < info["min_dihedral_deg"] < info["max_dihedral_deg"] < 180
    assert info["volume_cm3"] == pytest.approx((80 * 20 * 60 - 30 * 20 * 4) / 1000)
    assert bundle.build.requested_tets == 3000
    assert bundle.build.actual_tets == counts["tets"]


def test_bundle_geometry_in_metres(bundle_dir: Path) -> None:
    bundle = _read(bundle_dir)
    nodes = np.asarray(bundle.nodes, dtype=np.float64).reshape(-1, 3)
    tets = np.asarray(bundle.tets, dtype=np.int64).reshape(-1, 4)
    assert nodes.min(axis=0) == pytest.approx([0, 0, 0])
    assert nodes.max(axis=0) == pytest.approx([0.08, 0.02, 0.06])
    edges = nodes[tets[:, 1:]] - nodes[tets[:, :1]]
    assert (np.linalg.det(edges) > 0).all()
    fibers = np.asarray(bundle.tet_fiber).reshape(-1, 3)
    muscle = np.asarray(bundle.tet_muscle) >= 0
    assert np.linalg.norm(fibers[muscle], axis=1) == pytest.approx(1.0)
    assert not fibers[~muscle].any()
    fixed, jaw = set(bundle.fixed_nodes), set(bundle.jaw_nodes)
    assert fixed and jaw and not fixed & jaw
    assert nodes[list(fixed), 1] == pytest.approx(0.02)
    skin = np.asarray(bundle.skin_triangles).reshape(-1, 3)
    for marker in bundle.markers:
        corners = nodes[skin[marker.triangle]]
        on_skin = np.asarray(marker.barycentric) @ corners
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        normal /= np.linalg.norm(normal)
        position = on_skin + marker.offset_m * normal
        expected = {"lip": [0.04, -0.0005, 0.04], "chin": [0.04, -0.0005, 0.008]}
        if marker.name in expected:
            assert position == pytest.approx(expected[marker.name], abs=1e-9)
    assert bundle.jaw.slide_max_m == pytest.approx(0.006)
    assert [lm.name for lm in bundle.landmarks] == ["stomion"]


def test_bad_spec_fails_cleanly_and_writes_nothing(tmp_path: Path) -> None:
    anatomy = _anatomy()
    anatomy["muscles"][0]["fibers"] = [[[40, -10, 40], [40, 10, 40]]]  # type: ignore[index]
    spec = _write_spec(tmp_path / "spec", anatomy)
    out = tmp_path / "out"
    result = _run("build", str(spec), str(out))
    assert result.returncode == 1
    assert "outside the flesh volume" in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec"]


@pytest.fixture
def worker() -> Iterator[WorkerProcess]:
    process = WorkerProcess(WorkerSettings(request_timeout_s=30))
    yield process
    process.close()


def test_worker_loads_the_bundle(
    bundle_dir: Path, worker: WorkerProcess, tmp_path: Path
) -> None:
    worker.start()
    reply = worker.request(pb.LoadModel(path=str(bundle_dir)))
    bundle = _read(bundle_dir)
    loaded = reply.model_loaded
    assert loaded.tets == len(bundle.tets) // 4
    assert loaded.nodes == len(bundle.nodes) // 3
    assert loaded.markers == len(bundle.markers)
    manifest = json.loads((bundle_dir / "manifest.json").read_text())
    assert loaded.bundle_sha256 == manifest["model_pb_sha256"]

    corrupt = tmp_path / "model.pb"
    corrupt.write_bytes((bundle_dir / "model.pb").read_bytes()[:1000])
    with pytest.raises(WorkerRequestError) as error:
        worker.request(pb.LoadModel(path=str(corrupt)))
    assert error.value.code == "INVALID_ARGUMENT"
    assert "not a valid ModelBundle" in error.value.worker_message
