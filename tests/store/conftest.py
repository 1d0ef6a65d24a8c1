"""Store fixtures: every store test runs on SQLite and on PostgreSQL.

PostgreSQL comes from ``PHYSEME_TEST_POSTGRES_URL`` if set (a CI service), else a
throwaway server started by ``tests/services/postgres.sh`` for the session. Outside CI a
machine without PostgreSQL skips the PostgreSQL half; in CI (``CI=true``) that is a
failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from physeme.store import (
    Base,
    StoreSettings,
    TakeSpec,
    make_engine,
    make_session_factory,
    register_capture,
    register_model,
    upgrade_to_head,
)
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

REPO_ROOT = Path(__file__).resolve().parents[2]
POSTGRES_SH = REPO_ROOT / "tests" / "services" / "postgres.sh"


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """URL of a PostgreSQL database the tests may wipe."""
    given = os.environ.get("PHYSEME_TEST_POSTGRES_URL")
    if given:
        yield given
        return
    state_dir = tempfile.mkdtemp(prefix="physeme-pg-", dir="/tmp")
    try:
        started = subprocess.run(
            [str(POSTGRES_SH), "start", state_dir],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as error:
        started = subprocess.CompletedProcess([], 1, "", str(error))
    if started.returncode != 0:
        shutil.rmtree(state_dir, ignore_errors=True)
        message = (
            f"could not start PostgreSQL with {POSTGRES_SH}: {started.stderr.strip()}"
        )
        if _in_ci():
            pytest.fail(message)
        pytest.skip(message)
    try:
        yield started.stdout.strip().splitlines()[-1]
    finally:
        subprocess.run(
            [str(POSTGRES_SH), "stop", state_dir], capture_output=True, check=False
        )


def _wipe_postgres(engine: Engine) -> None:
    with engine.begin() as connection:
        connection.execute(text("DROP SCHEMA public CASCADE"))
        connection.execute(text("CREATE SCHEMA public"))


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def engine(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Engine]:
    """A migrated database of each kind, shared by the session (rows wiped per test)."""
    settings = StoreSettings(sqlite_busy_timeout_s=10)
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'store.db'}"
        engine = make_engine(url, settings)
    else:
        engine = make_engine(request.getfixturevalue("postgres_url"), settings)
        _wipe_postgres(engine)
    upgrade_to_head(engine)
    yield engine
    engine.dispose()


def _wipe_rows(engine: Engine) -> None:
    tables = list(reversed(Base.metadata.sorted_tables))
    with engine.begin() as connection:
        if engine.dialect.name == "postgresql":
            names = ", ".join(t.name for t in tables)
            connection.execute(text(f"TRUNCATE {names} RESTART IDENTITY CASCADE"))
        else:
            for table in tables:
                connection.execute(table.delete())


@pytest.fixture
def sessions(engine: Engine) -> Iterator[sessionmaker[Session]]:
    """A session factory on the test's database; every row is deleted afterwards."""
    yield make_session_factory(engine)
    _wipe_rows(engine)


@pytest.fixture
def session(sessions: sessionmaker[Session]) -> Iterator[Session]:
    """One session for the test (rolled back and closed afterwards)."""
    with sessions() as session:
        yield session
        session.rollback()


@dataclass(frozen=True)
class Seeded:
    """Ids of a model and a capture with takes, committed."""

    model_id: int
    capture_id: int
    take_ids: list[int]
    frames: dict[int, int]


def seed_catalog(
    sessions: sessionmaker[Session], frames: tuple[int, ...] = (40, 25)
) -> Seeded:
    """Registers one model and one capture whose takes have ``frames`` frames."""
    with sessions.begin() as session:
        model, _ = register_model(
            session,
            name="subject-1",
            content_hash="a" * 64,
            path="/models/s1.pb",
            node_count=1000,
            element_count=4000,
            muscle_count=4,
            marker_count=10,
        )
        capture, _ = register_capture(
            session,
            name="session-1",
            content_hash="b" * 64,
            path="/captures/s1",
            takes=[
                TakeSpec(
                    name=f"take-{i}",
                    content_hash=f"{i:064x}",
                    path=f"/captures/s1/{i}",
                    frame_count=n,
                    rate_hz=120.0,
                    marker_count=10,
                )
                for i, n in enumerate(frames)
            ],
        )
        return Seeded(
            model_id=model.id,
            capture_id=capture.id,
            take_ids=[t.id for t in capture.takes],
            frames={t.id: t.frame_count for t in capture.takes},
        )


@pytest.fixture
def seeded(sessions: sessionmaker[Session]) -> Seeded:
    """A committed model and capture (takes of 40 and 25 frames)."""
    return seed_catalog(sessions)
