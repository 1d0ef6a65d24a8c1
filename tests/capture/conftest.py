"""Fixtures for capture tests: the vendor C3D files and small synthetic takes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.capture import MarkerTake


@pytest.fixture(scope="session")
def mocap(shared_data: Path) -> Path:
    """The folder of vendor C3D files (../shared/data/mocap)."""
    return shared_data / "mocap"


@pytest.fixture
def small_take() -> MarkerTake:
    """5 markers × 40 frames at 120 Hz, smooth motion, with a few gaps."""
    rng = np.random.default_rng(7)
    t = np.arange(40) / 120.0
    base = rng.uniform(-80.0, 80.0, size=(5, 3))
    positions = base[None] + 3.0 * np.sin(2 * np.pi * 2.0 * t)[:, None, None] * rng.normal(
        size=(1, 5, 3)
    )
    positions[3:7, 1] = np.nan  # marker b missing over frames 3..6
    positions[0, 4] = np.nan
    positions[39, 0] = np.nan
    return MarkerTake(
        positions=positions,
        marker_names=("a", "b", "c:upper lip", "d_x", "e"),
        rate_hz=120.0,
        first_frame=11,
    )
