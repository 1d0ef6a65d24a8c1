"""Engines and sessions from a URL: SQLite (the embedded default) or PostgreSQL.

SQLite connections are set up on connect for a multi-threaded orchestrator: WAL journal
(readers do not block the writer), foreign keys on, a busy timeout, ``synchronous=NORMAL``
(durable at every checkpoint, safe with WAL). Python's ``sqlite3`` module is told to keep
out of transaction handling, and SQLAlchemy issues ``BEGIN`` itself, so that savepoints
(used by :func:`physeme.store.create_job`) work and ``BEGIN IMMEDIATE`` can be chosen.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, Connection, make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

from physeme.store.errors import StoreError
from physeme.store.settings import StoreSettings


def make_engine(url: str | URL | None = None, settings: StoreSettings | None = None) -> Engine:
    """Creates an engine for ``url`` (default: ``settings.resolved_url()``).

    Args:
        url: A SQLAlchemy URL: ``sqlite:///path.db`` or ``postgresql+psycopg://...``.
            ``sqlite://`` (in memory) is refused: every connection would see its own
            empty database.
        settings: Timeouts and pool size; default: from the environment.

    Returns:
        The engine. The schema is not touched: call
        :func:`physeme.store.upgrade_to_head` at start-up.

    Raises:
        StoreError: The URL names another backend or an in-memory SQLite database.
    """
    settings = settings if settings is not None else StoreSettings()
    parsed = make_url(url if url is not None else settings.resolved_url())
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        return _sqlite_engine(parsed, settings)
    if backend == "postgresql":
        if parsed.get_driver_name() not in {"psycopg"}:
            parsed = parsed.set(drivername="postgresql+psycopg")
        return create_engine(
            parsed, echo=settings.echo, pool_size=settings.pool_size, pool_pre_ping=True
        )
    raise StoreError(
        f"unsupported database {parsed.render_as_string(hide_password=True)}: "
        "use sqlite:///PATH or postgresql+psycopg://..."
    )


def _sqlite_engine(url: URL, settings: StoreSettings) -> Engine:
    if not url.database or url.database == ":memory:" or url.database.startswith("file::memory"):
        raise StoreError("in-memory SQLite cannot be shared between connections; give a file")
    Path(url.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url, echo=settings.echo, connect_args={"timeout": settings.sqlite_busy_timeout_s}
    )
    busy_ms = int(settings.sqlite_busy_timeout_s * 1000)
    begin = "BEGIN IMMEDIATE" if settings.sqlite_begin == "immediate" else "BEGIN"

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: sqlite3.Connection, _record: ConnectionPoolEntry) -> None:
        # No implicit BEGINs from the driver: SQLAlchemy's "begin" hook below owns them.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={busy_ms}")
            cursor.execute("PRAGMA synchronous=NORMAL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        connection.exec_driver_sql(begin)

    return engine


def make_session_factory(engine: Engine, **options: Any) -> sessionmaker[Session]:
    """A session factory for ``engine``; objects stay readable after commit."""
    options.setdefault("expire_on_commit", False)
    return sessionmaker(bind=engine, **options)
