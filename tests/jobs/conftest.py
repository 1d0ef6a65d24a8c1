"""Fixtures of the runner tests: a tiny real face model, a synthetic capture, the store.

The model is a thick box with a mouth slot, two muscles and eight skin markers (the
shape of ``tests/model/test_bundle.py``), built by the real ``physeme-model`` in about a
second. Its capture is made by the real worker: a smooth activation and jaw sequence is
forward-simulated (``Forward``), and the simulated marker positions become a take (mm,
content-addressed .npz), so the inverse solve has an exact answer to find.

The store fixtures come from ``tests/store/conftest.py`` (SQLite and PostgreSQL).
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.capture.arrays import write_take_arrays
from physeme.capture.take import MarkerTake
from physeme.model.bundle import read_bundle
from physeme.settings import WorkerSettings
from physeme.store import TakeSpec, create_job, register_capture, register_model
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from sqlalchemy.orm import Session, sessionmaker

REPO_ROOT = Path(__file__).resolve().parents[2]
MODEL_BINARY = REPO_ROOT / "build" / "workers" / "physeme-model"


def _load_store_fixtures() -> Any:
    path = REPO_ROOT / "tests" / "store" / "conftest.py"
    name = "physeme_tests_store_fixtures"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


_store = _load_store_fixtures()
postgres_url = _store.postgres_url
engine = _store.engine
sessions = _store.sessions

XS, YS, ZS = (0.0, 25.0, 55.0, 80.0), (0.0, 20.0), (0.0, 28.0, 32.0, 60.0)
SLOT = (1, 0, 1)  # the lattice cell left empty: the mouth
MARKERS_MM = [
    [20, -0.5, 40], [40, -0.5, 40], [60, -0.5, 40], [40, -0.5, 52],
    [15, -0.5, 15], [40, -0.5, 8], [65, -0.5, 15], [30, -0.5, 22],
]  # fmt: skip


def surface_obj() -> str:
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


def anatomy() -> dict[str, object]:
    """The tiny face: two muscles, a jaw, eight non-rigid skin markers."""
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
        "markers": [{"name": f"m{i}", "position": p} for i, p in enumerate(MARKERS_MM)],
    }


@dataclass(frozen=True)
class TinyModel:
    """A built bundle and what the store needs to know about it."""

    path: Path
    sha256: str
    nodes: int
    tets: int
    muscles: int
    marker_names: tuple[str, ...]


def build_tiny_model(root: Path, tets: int = 1500) -> TinyModel:
    """Writes the spec under ``root`` and builds it with ``physeme-model``."""
    if not MODEL_BINARY.is_file():
        pytest.fail(f"{MODEL_BINARY} is missing: build the workers first (make build)")
    spec = root / "spec"
    spec.mkdir(parents=True)
    (spec / "anatomy.json").write_text(json.dumps(anatomy(), indent=2))
    (spec / "surface.obj").write_text(surface_obj())
    out = root / "bundle"
    result = subprocess.run(
        [str(MODEL_BINARY), "build", str(spec), str(out), "--tets", str(tets), "--output", "json"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    bundle = read_bundle(out)
    return TinyModel(
        path=out,
        sha256=bundle.sha256,
        nodes=len(bundle.nodes_m),
        tets=len(bundle.tets),
        muscles=len(bundle.muscle_names),
        marker_names=tuple(bundle.marker_names),
    )


def truth_sequence(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth activation (frames × 2) and jaw (frames × 3) sequence: two bumps."""
    t = np.arange(frames) / max(1, frames - 1)
    a0 = 0.3 * np.sin(np.pi * t) ** 2
    a1 = 0.2 * np.sin(2 * np.pi * t) ** 2
    jaw = np.zeros((frames, 3))
    jaw[:, 0] = 0.05 * np.sin(np.pi * t)
    return np.stack([a0, a1], axis=1), jaw


def synthesize_take(model: TinyModel, frames: int, directory: Path) -> tuple[Path, str]:
    """Forward-simulates :func:`truth_sequence`; stores the markers (mm) as a take file."""
    activations, jaw = truth_sequence(frames)
    request = pb.Forward(
        frames=[
            pb.ForwardInput(activations=list(a), jaw=list(j))
            for a, j in zip(activations, jaw, strict=True)
        ]
    )
    markers = []
    with WorkerProcess(WorkerSettings(threads=1)) as worker:
        worker.request(pb.LoadModel(path=str(model.path)))
        for reply in worker.stream(request, lambda e: e.HasField("forward_done")):
            if reply.HasField("forward_frame"):
                m = np.frombuffer(reply.forward_frame.marker_positions, dtype="<f8")
                markers.append(m.reshape(-1, 3))
    positions_mm = np.array(markers) * 1e3
    # Columns in reverse model order: the runner must map them by name.
    take = MarkerTake(
        positions=positions_mm[:, ::-1],
        marker_names=tuple(reversed(model.marker_names)),
        rate_hz=120.0,
        first_frame=1,
    )
    stored = write_take_arrays(take, directory)
    return stored.path, stored.sha256


@dataclass(frozen=True)
class Capture:
    """The synthetic take on disk."""

    path: Path
    sha256: str
    frames: int


#: Frames of the synthetic take: 2 shards × 80, so a worker killed mid-shard is still
#: solving when the signal lands (the tiny model solves ~100 frames/s on a quiet machine).
TAKE_FRAMES = 160


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> TinyModel:
    return build_tiny_model(tmp_path_factory.mktemp("tiny-model"))


@pytest.fixture(scope="session")
def tiny_capture(
    tiny_model: TinyModel, tmp_path_factory: pytest.TempPathFactory
) -> Capture:
    path, sha = synthesize_take(
        tiny_model, TAKE_FRAMES, tmp_path_factory.mktemp("takes")
    )
    return Capture(path=path, sha256=sha, frames=TAKE_FRAMES)


#: Job options of every test job: two shards with a short burn-in, exact Jacobians and
#: tight equilibria. Exact keeps the tiny job slow enough (about a second) for the cancel
#: and kill tests to land mid-run; with the default reuse policy it finished before the
#: cancel in CI. Tight equilibria make a resumed shard repeat a clean run to ~3e-5 in the
#: activations, so the resume tests can tell a wrong warm start from solver tolerance:
#: at the default 0.1 N this soft model's resumed frames differed by up to 4e-3 in the
#: activations and 1.3e-3 rad in the jaw (CI), the size of the truth tolerances.
JOB_OPTIONS = {
    "shard_count": 2,
    "burn_in_frames": 3,
    "max_lm_iterations": 50,
    "jacobian": "exact",
    "equilibrium_tolerance_n": 1e-3,
}


def assert_same_as_reference(
    res: dict[str, np.ndarray], reference: dict[str, np.ndarray]
) -> None:
    """Equal to a clean run within what the tight equilibria of the test jobs leave open.

    Resumed after every other committed frame of both shards, the worst differences were
    3.3e-5 in the activations and 4.5e-6 rad in the jaw (``JOB_OPTIONS``: 1e-3 N); warm
    started from the frame before the committed one instead, typically 2-3e-4 and 4-9e-5.
    """
    assert np.array_equal(res["frame"], reference["frame"])
    assert np.abs(res["activations"] - reference["activations"]).max() < 1.5e-4
    assert np.abs(res["jaw"] - reference["jaw"]).max() < 2.5e-5


def register_tiny(
    session: Session, model: TinyModel, capture: Capture
) -> tuple[Any, Any]:
    """Registers the tiny model and its one-take capture (idempotently): (model, capture) rows."""
    stored_model, _ = register_model(
        session,
        name="tiny",
        content_hash=model.sha256,
        path=str(model.path),
        node_count=model.nodes,
        element_count=model.tets,
        muscle_count=model.muscles,
        marker_count=len(model.marker_names),
    )
    stored_capture, _ = register_capture(
        session,
        name="synthetic",
        content_hash=capture.sha256,
        path=str(capture.path.parent),
        takes=[
            TakeSpec(
                name="take-1",
                content_hash=capture.sha256,
                path=str(capture.path),
                frame_count=capture.frames,
                rate_hz=120.0,
                marker_count=len(model.marker_names),
            )
        ],
    )
    return stored_model, stored_capture


def submit_job(
    sessions: sessionmaker[Session],
    model: TinyModel,
    capture: Capture,
    key: str,
    options: dict[str, Any] | None = None,
) -> int:
    """Registers the model and the take (idempotently) and submits a pending job."""
    with sessions.begin() as session:
        stored_model, stored_capture = register_tiny(session, model, capture)
        job, _ = create_job(
            session,
            idempotency_key=key,
            kind="inverse",
            model_id=stored_model.id,
            take_ids=[t.id for t in stored_capture.takes],
            capture_id=stored_capture.id,
            options=dict(options if options is not None else JOB_OPTIONS),
        )
        return job.id
