"""REST fixtures: the app served by a real uvicorn on loopback, on SQLite and PostgreSQL.

The databases come from the store's fixtures (``tests/store/conftest.py``, imported
below, so PostgreSQL is the same throwaway server from ``tests/services/postgres.sh``).
One server per database for the session; rows are wiped after every test and each test
gets fresh tokens of every role.
"""

from __future__ import annotations

import importlib.util
import socket
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from physeme.api import ApiSettings, create_app
from physeme.store import TokenRole, create_token
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker


def _load_store_fixtures() -> Any:
    path = Path(__file__).resolve().parents[1] / "store" / "conftest.py"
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
# Re-exported: pytest registers fixtures found in a conftest's namespace.
postgres_url = _store.postgres_url
engine = _store.engine
sessions = _store.sessions
Seeded = _store.Seeded
seed_catalog = _store.seed_catalog

#: Request body limit the test servers use (small, so the 413 test stays cheap).
TEST_MAX_BODY = 64 * 1024


@dataclass
class LiveServer:
    """A uvicorn server in a background thread."""

    url: str
    engine: Engine
    data_root: Path
    server: uvicorn.Server
    thread: threading.Thread


def start_server(
    app: object, *, timeout: float = 20.0
) -> tuple[uvicorn.Server, threading.Thread, str]:
    """Runs ``app`` under uvicorn on 127.0.0.1 at a free port; returns (server, thread, url)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(
        app,  # type: ignore[arg-type]
        log_level="warning",
        access_log=False,
        lifespan="on",
        timeout_keep_alive=30,
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(
        target=server.run, kwargs={"sockets": [sock]}, daemon=True
    )
    thread.start()
    deadline = time.monotonic() + timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.01)
    return server, thread, f"http://127.0.0.1:{port}"


def stop_server(server: uvicorn.Server, thread: threading.Thread) -> None:
    server.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="session")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The one data root of the test servers."""
    return tmp_path_factory.mktemp("data-root").resolve()


@pytest.fixture(scope="session")
def live(engine: Engine, data_root: Path) -> Iterator[LiveServer]:
    """The app on a real uvicorn server, one per database kind."""
    settings = ApiSettings(data_roots=[data_root], max_body_bytes=TEST_MAX_BODY)
    app = create_app(settings, engine=engine)
    server, thread, url = start_server(app)
    try:
        yield LiveServer(
            url=url, engine=engine, data_root=data_root, server=server, thread=thread
        )
    finally:
        stop_server(server, thread)


@dataclass(frozen=True)
class Tokens:
    """One token string per role, and a revoked one."""

    viewer: str
    submitter: str
    admin: str
    revoked: str


@pytest.fixture
def tokens(sessions: sessionmaker[Session]) -> Tokens:
    from physeme.store import revoke_token

    with sessions.begin() as session:
        _, viewer = create_token(session, name="viewer", role=TokenRole.VIEWER)
        _, submitter = create_token(session, name="submitter", role=TokenRole.SUBMITTER)
        _, admin = create_token(session, name="admin", role=TokenRole.ADMIN)
        gone, revoked = create_token(session, name="gone", role=TokenRole.ADMIN)
        revoke_token(session, gone.id)
    return Tokens(viewer=viewer, submitter=submitter, admin=admin, revoked=revoked)


@pytest.fixture
def seeded(sessions: sessionmaker[Session]) -> Any:
    """A committed model and capture (takes 'take-0' of 40 and 'take-1' of 25 frames)."""
    return seed_catalog(sessions)


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def client(live: LiveServer) -> Iterator[httpx.Client]:
    """An HTTP client of the live server (no token)."""
    with httpx.Client(base_url=live.url, timeout=30) as http:
        yield http


@pytest.fixture
def submitter(live: LiveServer, tokens: Tokens) -> Iterator[httpx.Client]:
    """An HTTP client of the live server with the submitter token."""
    with httpx.Client(
        base_url=live.url, timeout=30, headers=bearer(tokens.submitter)
    ) as http:
        yield http


@pytest.fixture
def viewer(live: LiveServer, tokens: Tokens) -> Iterator[httpx.Client]:
    """An HTTP client of the live server with the viewer token."""
    with httpx.Client(
        base_url=live.url, timeout=30, headers=bearer(tokens.viewer)
    ) as http:
        yield http


@pytest.fixture
def job_body(seeded: Any) -> dict[str, object]:
    """A valid submission body for the seeded model and capture."""
    return {
        "kind": "inverse",
        "model_id": seeded.model_id,
        "capture_id": seeded.capture_id,
        "takes": "all",
        "options": {"temporal_weight": 0.2},
    }


@pytest.fixture
def serve_app() -> Iterator[Any]:
    """Starts extra apps on live servers for one test: ``url = serve_app(app)``."""
    started: list[tuple[uvicorn.Server, threading.Thread]] = []

    def serve(app: object) -> str:
        server, thread, url = start_server(app)
        started.append((server, thread))
        return url

    yield serve
    for server, thread in started:
        stop_server(server, thread)
