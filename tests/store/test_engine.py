"""Engines: SQLite set up for concurrency, URLs, UTC timestamps on both backends."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import pytest
from physeme.errors import PhysemeError
from physeme.store import Job, StoreError, StoreSettings, create_job, make_engine
from sqlalchemy import Engine, select, text
from sqlalchemy.orm import Session, sessionmaker


def test_sqlite_connections_use_wal_foreign_keys_and_busy_timeout(
    tmp_path: Path,
) -> None:
    engine = make_engine(
        f"sqlite:///{tmp_path / 'x.db'}", StoreSettings(sqlite_busy_timeout_s=7)
    )
    with engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() == 7000
    engine.dispose()


def test_default_url_is_sqlite_under_the_data_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("PHYSEME_STORE_URL", raising=False)
    monkeypatch.setenv("PHYSEME_STORE_DATA_DIR", str(tmp_path / "data"))
    settings = StoreSettings()
    assert settings.resolved_url() == f"sqlite:///{tmp_path / 'data' / 'physeme.db'}"
    engine = make_engine(settings=settings)
    with engine.connect() as connection:
        connection.execute(text("SELECT 1"))
    assert (tmp_path / "data" / "physeme.db").is_file()
    engine.dispose()


def test_url_from_environment_is_a_secret(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PHYSEME_STORE_URL", "postgresql+psycopg://u:hunter2@db/physeme")
    settings = StoreSettings()
    assert "hunter2" not in repr(settings)
    assert settings.resolved_url().endswith("@db/physeme")


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:", "mysql://db/x"])
def test_unusable_urls_are_refused_with_a_physeme_error(url: str) -> None:
    with pytest.raises(StoreError) as caught:
        make_engine(url)
    assert isinstance(caught.value, PhysemeError)


def test_timestamps_come_back_aware_utc(
    engine: Engine, sessions: sessionmaker[Session], seeded: Any
) -> None:
    created = datetime(
        2026, 12, 12, 23, 0, 0, 123456, tzinfo=timezone(timedelta(hours=2))
    )
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="k",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
        )
        job.created_at = created
    with sessions() as session:
        stored = session.scalars(select(Job)).one()
        assert stored.created_at == created
        assert stored.created_at.tzinfo is UTC
        assert stored.created_at.hour == 21
        # Ordering and comparison happen in the database, in UTC.
        later = session.scalars(
            select(Job).where(Job.created_at > created - timedelta(seconds=1))
        )
        assert [j.id for j in later] == [stored.id]


def test_naive_timestamps_are_refused(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions() as session:
        job, _ = create_job(
            session,
            idempotency_key="k",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
        )
        job.started_at = datetime(2026, 1, 1)
        with pytest.raises(Exception, match="naive datetime"):
            session.flush()
