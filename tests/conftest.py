"""Shared pytest fixtures: where the repository, its build and the shared data are."""

from __future__ import annotations

import os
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
