"""Fixtures of the dashboard tests: the built page, Debian's chromium, a real server.

``dashboard_served`` is a real ``physeme serve`` process (SQLite store in a temporary
folder) with a real API token from ``physeme token create``, the tiny face model and a
synthetic take registered in its store, and a skin sequence forward-simulated by the real
``physeme-worker`` in its sequence root. The page is built afresh once per session
(``node build.mjs`` in ``orchestrator/web``, about a second) from the npm packages that
``deploy/setup.sh`` installed; nothing is fetched from the internet.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
WEB_PROJECT = REPO_ROOT / "orchestrator" / "web"
DIST = REPO_ROOT / "orchestrator" / "src" / "physeme" / "web" / "static" / "dist"
PHYSEME = Path(sys.executable).parent / "physeme"
CHROMIUM = Path(os.environ.get("PHYSEME_TEST_CHROMIUM", "/usr/bin/chromium"))
#: Screenshots also go here (besides each test's tmp dir), for people to look at.
SCREENSHOTS = REPO_ROOT / "out" / "screenshots"


def _load_jobs_helpers() -> Any:
    name = "physeme_tests_jobs_helpers"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, REPO_ROOT / "tests" / "jobs" / "conftest.py"
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


jobs_helpers = _load_jobs_helpers()


@pytest.fixture(scope="session")
def dashboard_dist() -> Path:
    """The page built from orchestrator/web (fails with a hint if npm ci has not run)."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is not installed: run deploy/setup.sh")
    if not (WEB_PROJECT / "node_modules" / "three").is_dir():
        pytest.fail(
            f"{WEB_PROJECT}/node_modules is missing: run deploy/setup.sh (npm ci)"
        )
    built = subprocess.run(
        [node, "build.mjs"],
        cwd=WEB_PROJECT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert built.returncode == 0, built.stderr
    assert (DIST / "index.html").is_file() and (DIST / "dashboard.js").is_file()
    return DIST


@pytest.fixture(scope="session")
def chromium() -> Path:
    if not CHROMIUM.is_file():
        pytest.fail(
            f"{CHROMIUM} is missing: run deploy/setup.sh (apt package chromium)"
        )
    return CHROMIUM


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def physeme(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> str:
    """Runs the physeme CLI; returns its stdout (fails the test on a non-zero exit)."""
    result = subprocess.run(
        [str(PHYSEME), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        check=False,
    )
    assert result.returncode == 0, f"physeme {' '.join(args)}: {result.stderr}"
    return result.stdout


@dataclass
class Served:
    """A running ``physeme serve`` and what is in its store."""

    url: str
    store_url: str
    token: str
    env: dict[str, str]
    model_id: int
    capture_id: int
    sequence_root: Path
    process: subprocess.Popen[str]


def _register(store_url: str, model: Any, take: Any) -> tuple[int, int]:
    from physeme.store import (
        make_engine,
        make_session_factory,
    )

    engine = make_engine(store_url)
    try:
        with make_session_factory(engine).begin() as session:
            stored_model, capture = jobs_helpers.register_tiny(session, model, take)
            _current_physeme_set(session)
            return stored_model.id, capture.id
    finally:
        engine.dispose()


def _current_physeme_set(session: Any) -> None:
    """A small current physeme set (synthetic takes), for the store view."""
    from physeme.physemes import extract_physemes
    from physeme.physemes.synthetic import synthetic_take
    from physeme.store.physemes import (
        SetValidation,
        build_set,
        switch_current,
        validate_set,
    )

    physemes = []
    for seed, phones in enumerate(
        [
            [("pau", 0.1), ("s", 0.1), ("iy", 0.15), ("p", 0.08), ("pau", 0.1)],
            [
                ("pau", 0.1),
                ("g", 0.08),
                ("r", 0.08),
                ("ay", 0.2),
                ("n", 0.08),
                ("pau", 0.1),
            ],
        ]
    ):
        take, timeline = synthetic_take(f"word-{seed}", phones, muscles=2, seed=seed)
        physemes.extend(extract_physemes(take, timeline).physemes)
    built = build_set(session, physemes, input_hash="d" * 64, source="test")
    validate_set(session, built.id, SetValidation(max_out_of_bounds_fraction=1.0))
    switch_current(session, built.id)


#: Frames of the take the browser watches being solved (slow enough to see it advance).
WATCHED_FRAMES = 600
#: Frames of the skin sequence the viewer plays.
SEQUENCE_FRAMES = 48


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return jobs_helpers.build_tiny_model(tmp_path_factory.mktemp("tiny-model"))


@pytest.fixture(scope="session")
def watched_take(tiny_model: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    path, sha = jobs_helpers.synthesize_take(
        tiny_model, WATCHED_FRAMES, tmp_path_factory.mktemp("takes")
    )
    return jobs_helpers.Capture(path=path, sha256=sha, frames=WATCHED_FRAMES)


@pytest.fixture(scope="session")
def sequence_root(tiny_model: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A sequence root holding one forward simulation of the tiny model ('tiny-forward')."""
    from physeme.web import PhoneSpan, simulate_sequence

    root = tmp_path_factory.mktemp("sequences")
    activations, jaw = jobs_helpers.truth_sequence(SEQUENCE_FRAMES)
    # Louder than the inverse test's signal, so the skin visibly moves.
    activations = activations * 3.0
    seconds = SEQUENCE_FRAMES / 60.0
    simulate_sequence(
        root / "tiny-forward",
        tiny_model.path,
        activations,
        jaw * 2.0,
        rate_hz=60.0,
        name="tiny face, forward",
        phones=[
            PhoneSpan("HH", 0.0, seconds / 3),
            PhoneSpan("AY", seconds / 3, 2 * seconds / 3),
            PhoneSpan("pau", 2 * seconds / 3, seconds),
        ],
        up=(0.0, 0.0, 1.0),
        front=(0.0, -1.0, 0.0),
    )
    return root


@pytest.fixture(scope="session")
def dashboard_served(
    tmp_path_factory: pytest.TempPathFactory,
    dashboard_dist: Path,
    tiny_model: Any,
    watched_take: Any,
    sequence_root: Path,
) -> Iterator[Served]:
    """``physeme serve`` on a free port, with a token, the tiny model and take registered."""
    home = tmp_path_factory.mktemp("served")
    store_url = f"sqlite:///{home / 'store.db'}"
    env = {
        "PHYSEME_STORE_URL": store_url,
        "PHYSEME_API_DATA_ROOTS": str(home),
        "PHYSEME_API_PROGRESS_CACHE_S": "0",
        "PHYSEME_WEB_SEQUENCE_ROOTS": str(sequence_root),
        "PHYSEME_WEB_STREAM_POLL_S": "0.2",
    }
    port = free_port()
    process = subprocess.Popen(
        [str(PHYSEME), "serve", "--port", str(port), "--log-level", "warning"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "physeme serve did not come up"
            time.sleep(0.1)
        created = json.loads(
            physeme(
                "token",
                "create",
                "dashboard-test",
                "--role",
                "submitter",
                "--output",
                "json",
                env=env,
            )
        )
        model_id, capture_id = _register(store_url, tiny_model, watched_take)
        yield Served(
            url=url,
            store_url=store_url,
            token=created["token"],
            env=env,
            model_id=model_id,
            capture_id=capture_id,
            sequence_root=sequence_root,
            process=process,
        )
    finally:
        process.terminate()
        try:
            process.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()
