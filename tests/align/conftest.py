"""Fixtures for the alignment tests: the LibriVox clips and goforward.raw of the shared data.

The clips are ``speech/librivox/sense_and_sensibility_01_austen_64kb-<id>.*`` with ids
0870, 0880, 0890, 0920 and 0930 (test modules parametrize over them).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def librivox(shared_data: Path) -> Path:
    return shared_data / "speech" / "librivox"


@pytest.fixture(scope="session")
def clip_file(librivox: Path) -> Callable[[str, str], Path]:
    """``clip_file("0870", ".wav")`` → that clip's file."""

    def path(clip: str, suffix: str) -> Path:
        return librivox / f"sense_and_sensibility_01_austen_64kb-{clip}{suffix}"

    return path


@pytest.fixture(scope="session")
def goforward_raw(shared_data: Path) -> Path:
    """16 kHz s16le mono PCM saying "go forward ten meters"."""
    return shared_data / "speech" / "goforward" / "goforward.raw"
