"""Fixtures for the generated speech capture: espeak-ng, and the demo corpus made once.

The tests need espeak-ng (Debian ``espeak-ng``, which brings ``libespeak-ng1``; the
deploy setup installs it). Where the library is missing they are skipped, except in CI,
where that is a failure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from physeme.capture.speech import (
    SpeechSynthesisError,
    SpeechTake,
    generate_speech_takes,
)
from physeme.capture.speech.espeak import synthesize


@pytest.fixture(scope="session")
def espeak() -> None:
    """Skips (fails in CI) when espeak-ng cannot speak."""
    try:
        synthesize("a")
    except SpeechSynthesisError as err:
        if os.environ.get("CI", "").lower() in {"1", "true", "yes"}:
            pytest.fail(f"espeak-ng is required in CI: {err}")
        pytest.skip(f"espeak-ng is not usable here: {err}")


@pytest.fixture(scope="session")
def demo_dir(espeak: None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo corpus (76 takes + 10 held-out), generated once with seed 0 (~15 s)."""
    out = tmp_path_factory.mktemp("speech_demo")
    generate_speech_takes(out, "demo", seed=0)
    return out


@pytest.fixture(scope="session")
def demo_takes(demo_dir: Path) -> list[SpeechTake]:
    """The demo corpus's takes, read back from its files."""
    from physeme.capture.speech import load_speech_takes

    return load_speech_takes(demo_dir)
