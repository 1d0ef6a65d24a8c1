"""Shared pytest fixtures: where the repository, its build and the shared data are."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data set beside the repository (``../shared/data``).

    Tests that use it must run in CI: there a missing folder is a failure, not a
    skip. Elsewhere (a checkout without the data) they are skipped.
    """
    path = Path(
        os.environ.get("PHYSEME_SHARED_DATA", REPO_ROOT.parent / "shared" / "data")
    )
    if not path.is_dir():
        if _in_ci():
            pytest.fail(f"shared data not found at {path} (CI must have it)")
        pytest.skip(f"shared data not found at {path}")
    return path


@pytest.fixture(scope="session")
def generated_face_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The generated face (spec for ~30k tets) built into a model bundle, once per run.

    Returns the bundle directory; its anatomy spec is the sibling ``spec``.
    """
    from physeme.model.generate import generate_face
    from physeme.settings import find_executable

    root = tmp_path_factory.mktemp("generated-face")
    generate_face(root / "spec", target_tets=30000, seed=1)
    subprocess.run(
        [
            str(find_executable("physeme-model")),
            "build",
            str(root / "spec"),
            str(root / "bundle"),
            "--tets",
            "30000",
        ],
        check=True,
        capture_output=True,
        timeout=600,
    )
    return root / "bundle"
