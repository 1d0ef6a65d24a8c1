"""The ArtiSynth (Badin) face importer: the real face as a bundle the worker simulates.

Path (a) splits the original hexahedra and wedges into tets on the original
nodes; path (b) re-meshes the same boundary with TetGen (``physeme-model
build``) at a chosen resolution. Both must keep the source's counts, muscles and
node sets, load in the worker, and move the way a face moves.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from physeme.model.artisynth import (
    MODEL_FROM_SOURCE,
    ArtisynthError,
    ImportSummary,
    boundary_triangles,
    import_artisynth,
    intersecting_pairs,
    orient,
    read_ansys_elements,
    read_badin,
    split_elements,
    untangle_surface,
    write_bundle,
)
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from scipy.spatial import cKDTree

Array = npt.NDArray[np.float64]

# Forward responses of the two TetGen resolutions must agree this closely
# (relative L2 difference of the marker displacements; measured 0.082 between
# 43.8k and 82.7k tets).
REMESH_TOLERANCE = 0.2


@pytest.fixture(scope="module")
def badin(shared_data: Path) -> Path:
    return shared_data / "artisynth-badin"


PHYSEME = Path(sys.executable).parent / "physeme"


@pytest.fixture(scope="module")
def elements_import(
    badin: Path, tmp_path_factory: pytest.TempPathFactory
) -> ImportSummary:
    """Path (a) through the command a user runs (its JSON output is the summary)."""
    out = tmp_path_factory.mktemp("badin") / "elements"
    result = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "import-artisynth",
            str(badin),
            str(out),
            "--output",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["method"] == "elements" and data["bundle"] == str(out)
    data["bundle"] = Path(data["bundle"])
    return ImportSummary(**data)


@pytest.fixture(scope="module")
def elements_bundle(elements_import: ImportSummary) -> ModelBundle:
    return read_bundle(elements_import.bundle)


@pytest.fixture(scope="module")
def worker() -> Iterator[WorkerProcess]:
    with WorkerProcess(WorkerSettings(request_timeout_s=600)) as process:
        yield process


def simulate(
    worker: WorkerProcess,
    bundle: ModelBundle,
    jaw: tuple[float, float, float] = (0, 0, 0),
    **activations: float,
) -> tuple[Array, Array]:
    """(N × 3 node positions, M × 3 marker positions), metres, at equilibrium."""
    worker.request(pb.LoadModel(path=str(bundle.path)))
    a = np.zeros(len(bundle.muscle_names))
    for name, value in activations.items():
        a[bundle.muscle_names.index(name)] = value
    replies = list(
        worker.stream(
            pb.Forward(
                frames=[pb.ForwardInput(activations=list(a), jaw=list(jaw))],
                include_nodes=True,
            ),
            is_last=lambda r: r.HasField("forward_done"),
            timeout_per_reply=600,
        )
    )
    frame = replies[0].forward_frame
    assert frame.summary.status == "converged", frame.summary
    nodes = np.frombuffer(frame.node_positions, dtype=np.float64).reshape(-1, 3)
    markers = np.frombuffer(frame.marker_positions, dtype=np.float64).reshape(-1, 3)
    return nodes, markers


def landmark_node(bundle: ModelBundle, name: str) -> int:
    position = {lm.name: np.array(lm.position) for lm in bundle.proto.landmarks}[name]
    node = int(np.argmin(np.linalg.norm(bundle.nodes_m - position, axis=1)))
    assert (
        np.linalg.norm(bundle.nodes_m[node] - position) < 1e-6
    )  # a mesh node, not near one
    return node


# --- the source and the split ------------------------------------------------------------


def test_source_counts_match_the_files(badin: Path) -> None:
    source = read_badin(badin)
    assert len(source.nodes_m) == 8720
    assert len(source.elements) == 6342
    assert int(source.wedge.sum()) == 318
    assert len(source.muscles) == 11 and source.skipped_muscles == ["MAS"]
    assert all(
        (f[:, 1] <= 1e-9).all() for m in source.muscles for f in m.fibres_m
    )  # left side
    assert len(source.jaw_nodes) == 329


def test_a_cube_and_a_wedge_split_into_positive_tets_of_their_volume() -> None:
    cube = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [0, 0, 1],
            [1, 0, 1],
            [1, 1, 1],
            [0, 1, 1],
        ],
        dtype=float,
    )
    hexahedron = np.array([[0, 1, 2, 3, 4, 5, 6, 7]])
    tets, source, recut = split_elements(hexahedron, cube)
    assert len(tets) == 6 and recut == 0 and (source == 0).all()
    assert (orient(cube, tets) > 0).all()
    assert orient(cube, tets).sum() / 6 == pytest.approx(1.0)
    wedge = np.array([[0, 1, 2, 2, 4, 5, 6, 6]])
    tets, _, _ = split_elements(wedge, cube)
    assert len(tets) == 3
    assert orient(cube, tets).sum() / 6 == pytest.approx(0.5)


def test_neighbouring_elements_split_conformingly() -> None:
    # Two cubes sharing the face x = 1, numbered so that their smallest vertices differ.
    grid = np.array(
        [[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1, 2)], dtype=float
    )
    index = {tuple(p): i for i, p in enumerate(grid.astype(int).tolist())}

    def hexahedron(x0: int) -> list[int]:
        corners = [
            (0, 0, 0),
            (1, 0, 0),
            (1, 1, 0),
            (0, 1, 0),
            (0, 0, 1),
            (1, 0, 1),
            (1, 1, 1),
            (0, 1, 1),
        ]
        return [index[(x0 + dx, dy, dz)] for dx, dy, dz in corners]

    tets, _, _ = split_elements(np.array([hexahedron(0), hexahedron(1)]), grid)
    assert (orient(grid, tets) > 0).all()
    assert orient(grid, tets).sum() / 6 == pytest.approx(2.0)
    # Conforming: the closed boundary is exactly the outside of the 2 × 1 × 1 box.
    boundary = boundary_triangles(tets)
    assert len(boundary) == 2 * 10  # 10 unit squares, 2 triangles each
    assert not (np.abs(grid[boundary][:, :, 0] - 1.0) < 1e-12).all(axis=1).any()


def test_bad_elements_are_reported_with_their_line(tmp_path: Path) -> None:
    path = tmp_path / "face.elem"
    path.write_text("1 2 3 4 5 6 7 8 1 1 1 1 0 1\n1 2 3 3 5 5 5 5 1 1 1 1 0 2\n")
    with pytest.raises(ArtisynthError, match=r"face.elem:2: .*neither a hexahedron"):
        read_ansys_elements(path, 8)
    path.write_text("1 2 3 4 5 6 7 99 1 1 1 1 0 1\n")
    with pytest.raises(ArtisynthError, match=r"face.elem:1: node id out of range"):
        read_ansys_elements(path, 8)


def test_a_missing_file_is_named(badin: Path, tmp_path: Path) -> None:
    for name in ("face.node", "face.elem"):
        (tmp_path / name).symlink_to(badin / name)
    with pytest.raises(ArtisynthError, match="face_muscle_fibres.json: missing"):
        read_badin(tmp_path)


def test_the_command_reports_bad_input_in_one_line(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "import-artisynth",
            str(tmp_path / "nope"),
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 1
    message = " ".join(result.stderr.split())  # the console may wrap a long path
    assert "not a directory" in message and "Traceback" not in message
    assert not (tmp_path / "out").exists()


def test_crossing_triangles_are_found_and_a_clean_surface_is_left_alone() -> None:
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1.0]])
    closed = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    same, moved = untangle_surface(x, closed)
    assert moved == 0 and np.array_equal(same, x)
    crossing = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [0, 1, 0],
            [0.2, 0.2, -0.5],
            [0.3, 0.2, 0.6],
            [0.2, 0.3, 0.6],
        ]
    )
    pair = np.array([[0, 1, 2], [3, 4, 5]])
    assert intersecting_pairs(crossing, pair).tolist() == [[0, 1]]
    lifted = crossing + np.array(
        [[0, 0, 0]] * 3 + [[0, 0, 2]] * 3
    )  # the second one above
    assert len(intersecting_pairs(lifted, pair)) == 0
    with pytest.raises(ArtisynthError, match="still intersects"):
        untangle_surface(crossing, pair, max_rounds=0)


# --- path (a): the original elements ----------------------------------------------------


def test_elements_bundle_keeps_the_source_nodes_and_positive_tets(
    badin: Path, elements_import: ImportSummary, elements_bundle: ModelBundle
) -> None:
    source = read_badin(badin)
    bundle = elements_bundle
    assert len(bundle.nodes_m) == len(source.nodes_m) == 8720
    shift = bundle.nodes_m - source.nodes_m @ MODEL_FROM_SOURCE.T
    assert np.ptp(shift, axis=0).max() < 1e-12  # the same nodes, rigidly placed
    assert (orient(bundle.nodes_m, bundle.tets) > 0).all()
    assert len(bundle.tets) > 5 * 6024 + 3 * 318  # every hexahedron ≥ 5 tets, wedge 3
    # Conforming and complete: the tets fill exactly the volume their boundary encloses.
    surface = boundary_triangles(bundle.tets)
    x = bundle.nodes_m
    enclosed = np.einsum(
        "ij,ij->i", x[surface[:, 0]], np.cross(x[surface[:, 1]], x[surface[:, 2]])
    )
    assert orient(x, bundle.tets).sum() == pytest.approx(enclosed.sum(), rel=1e-9)
    assert bundle.proto.build.actual_tets == len(bundle.tets)
    with pytest.raises(ArtisynthError, match="already exists"):
        write_bundle(bundle.proto, bundle.path)
    # Some Badin elements are so distorted that the smallest-index cuts leave no
    # positive tiling; their faces were re-cut (and their neighbours' with them).
    assert 0 < elements_import.faces_recut < 200
    assert (
        elements_import.source_nodes,
        elements_import.source_elements,
        elements_import.source_wedges,
    ) == (8720, 6342, 318)


def test_elements_bundle_has_22_mirrored_muscles_and_disjoint_node_sets(
    badin: Path, elements_bundle: ModelBundle
) -> None:
    bundle = elements_bundle
    names = bundle.muscle_names
    assert len(names) == 22
    assert names[0::2] == [n[:-2] + "_l" for n in names[1::2]]
    centroids = bundle.nodes_m[bundle.tets].mean(axis=1)
    for m in range(0, 22, 2):
        left = centroids[bundle.tet_muscle == m].mean(axis=0)
        right = centroids[bundle.tet_muscle == m + 1].mean(axis=0)
        assert left[0] > 0 > right[0], names[m]  # x = the subject's left
        assert np.linalg.norm(left * [-1, 1, 1] - right) < 1e-3, names[
            m
        ]  # mirror images
    assert len(bundle.fixed_nodes) > 1000 and len(bundle.jaw_nodes) == 329
    assert not set(bundle.fixed_nodes.tolist()) & set(bundle.jaw_nodes.tolist())
    assert np.array_equal(bundle.jaw_nodes, read_badin(badin).jaw_nodes)
    assert len(bundle.marker_names) > 200 and 5 <= bundle.marker_rigid.sum() < 100


def test_orbicularis_oris_narrows_the_mouth_and_the_jaw_opens_the_lips(
    worker: WorkerProcess, elements_bundle: ModelBundle
) -> None:
    bundle = elements_bundle
    rest = bundle.nodes_m
    left, right = (
        landmark_node(bundle, "cheilion_l"),
        landmark_node(bundle, "cheilion_r"),
    )
    upper, lower = (
        landmark_node(bundle, "stomion_superius"),
        landmark_node(bundle, "stomion_inferius"),
    )
    oris = {n: 0.2 for n in bundle.muscle_names if n.startswith("orbicularis_oris")}
    pursed, _ = simulate(worker, bundle, **oris)
    width = np.linalg.norm(rest[left] - rest[right])
    assert (
        np.linalg.norm(pursed[left] - pursed[right]) < width - 3e-3
    )  # measured −7.6 mm
    opened, _ = simulate(worker, bundle, jaw=(0.08, 0.0, 0.0))
    gap = np.linalg.norm(rest[upper] - rest[lower])
    assert np.linalg.norm(opened[upper] - opened[lower]) > gap + 2e-3
    assert opened[lower, 1] < rest[lower, 1] - 2e-3  # the lower lip goes down


# --- path (b): TetGen at two resolutions ------------------------------------------------


@pytest.fixture(scope="module")
def remeshed(
    badin: Path, tmp_path_factory: pytest.TempPathFactory
) -> list[ModelBundle]:
    root = tmp_path_factory.mktemp("badin-remeshed")
    out = []
    for tets in (45_000, 90_000):
        summary = import_artisynth(badin, root / f"tets{tets}", tets=tets, quality=3.0)
        assert summary.method == "tetgen" and summary.build is not None
        out.append(read_bundle(root / f"tets{tets}"))
    return out


def test_remeshed_bundles_keep_muscles_and_node_set_meaning(
    elements_bundle: ModelBundle, remeshed: list[ModelBundle]
) -> None:
    coarse, fine = remeshed
    assert len(fine.tets) > 1.2 * len(coarse.tets)
    original = elements_bundle
    fixed_surface = set(original.fixed_nodes.tolist())
    jaw_surface = set(original.jaw_nodes.tolist())
    for bundle in remeshed:
        assert bundle.muscle_names == original.muscle_names
        assert bundle.marker_names == original.marker_names
        assert (orient(bundle.nodes_m, bundle.tets) > 0).all()
        assert len(bundle.fixed_nodes) and len(bundle.jaw_nodes)
        assert not set(bundle.fixed_nodes.tolist()) & set(bundle.jaw_nodes.tolist())
        # The original boundary vertices survive TetGen: (almost) every original node
        # of a set keeps its role; every re-meshed set node lies near the original
        # set (within an element, ~10 mm) and nearer it than the other set.
        tree = cKDTree(bundle.nodes_m)
        fixed_tree = cKDTree(original.nodes_m[sorted(fixed_surface)])
        jaw_tree = cKDTree(original.nodes_m[sorted(jaw_surface)])
        for original_set, new_set, own, other in (
            (fixed_surface, bundle.fixed_nodes, fixed_tree, jaw_tree),
            (jaw_surface, bundle.jaw_nodes, jaw_tree, fixed_tree),
        ):
            distance, match = tree.query(original.nodes_m[sorted(original_set)])
            kept = np.isin(match[distance < 1e-9], new_set).mean()
            assert kept > 0.9, kept
            near, _ = own.query(bundle.nodes_m[new_set])
            far, _ = other.query(bundle.nodes_m[new_set])
            assert np.median(near) < 3e-3 and near.max() < 12e-3
            assert (near < far).mean() > 0.95
        counts = np.bincount(bundle.tet_muscle[bundle.tet_muscle >= 0], minlength=22)
        assert (counts > 0).all()


def test_remeshed_resolutions_agree_on_the_forward_response(
    worker: WorkerProcess, remeshed: list[ModelBundle]
) -> None:
    activation = {
        n: 0.2 for n in remeshed[0].muscle_names if n.startswith("orbicularis_oris")
    }
    activation |= {"zygomaticus_major_l": 0.2, "zygomaticus_major_r": 0.2}
    moves = []
    for bundle in remeshed:
        _, markers = simulate(worker, bundle, **activation)
        moves.append(markers - bundle.marker_positions_m())
    coarse, fine = moves
    assert np.linalg.norm(fine, axis=1).max() > 3e-3  # the activation did move the face
    difference = np.linalg.norm(coarse - fine) / np.linalg.norm(fine)
    assert difference < REMESH_TOLERANCE, difference
