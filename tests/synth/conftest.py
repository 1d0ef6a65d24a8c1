"""Fixtures of the synthesis tests: the tiny real face model and a physeme library for it.

The model is the runner tests' tiny face (a box with a mouth slot, two muscles, a jaw,
eight markers, built by the real ``physeme-model``); the library is cut by the real
extractor from synthetic takes of two muscles (:func:`physeme.physemes.synthetic.synthetic_take`),
so a synthesis runs every real step — basis, selection, arrangement, forward simulation,
outputs — in seconds.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import pytest
from physeme.align import Phone
from physeme.physemes import Physeme, by_phone, extract_physemes

REPO_ROOT = Path(__file__).resolve().parents[2]


def _jobs_fixtures() -> Any:
    path = REPO_ROOT / "tests" / "jobs" / "conftest.py"
    name = "physeme_tests_jobs_fixtures"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _helpers() -> Any:
    if "synth_helpers" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "synth_helpers", Path(__file__).with_name("helpers.py")
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["synth_helpers"] = module
        spec.loader.exec_module(module)
    return sys.modules["synth_helpers"]


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return _jobs_fixtures().build_tiny_model(tmp_path_factory.mktemp("synth-model"))


@pytest.fixture(scope="session")
def library() -> dict[Phone, list[Physeme]]:
    physemes: list[Physeme] = []
    for signals, timeline in _helpers().library_takes():
        physemes.extend(extract_physemes(signals, timeline).physemes)
    return by_phone(physemes)
