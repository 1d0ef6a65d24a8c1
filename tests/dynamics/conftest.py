"""Fixtures of the dynamics and contact tests: the smallest generated face and a worker on it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker.bench_dynamics import build_generated_face
from physeme.worker.process import WorkerProcess


@pytest.fixture(scope="session")
def small_face_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The generated face at ~22k tets (the contact thresholds were set on it), built once."""
    return build_generated_face(
        tmp_path_factory.mktemp("small-face"), 22000, timeout_s=600
    )


@pytest.fixture(scope="session")
def small_face(small_face_bundle: Path) -> ModelBundle:
    return read_bundle(small_face_bundle)


@pytest.fixture(scope="module")
def face_worker(small_face_bundle: Path) -> Iterator[WorkerProcess]:
    """A worker holding the small face."""
    process = WorkerProcess(WorkerSettings(request_timeout_s=600))
    process.request(pb.LoadModel(path=str(small_face_bundle)))
    yield process
    process.close()
