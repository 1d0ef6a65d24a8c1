"""Fixtures of the face-model tests."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def ict_dir(shared_data: Path) -> Path:
    """The ICT-FaceKit folder of the real data set (neutral head, expression shapes)."""
    return shared_data / "ict-facekit"
