"""Schema migrations: bring a database to the schema of this code at start-up.

The Alembic environment ships inside the package (``physeme/store/migrations``), so an
installed orchestrator can migrate its database without a checkout. Developers write a
new revision with ``alembic -c orchestrator/alembic.ini revision --autogenerate -m ...``
(against ``PHYSEME_STORE_URL``) and check it by hand; ``tests/store`` asserts that the
migrated schema equals the models.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from alembic.util import CommandError
from sqlalchemy import Engine, text

from physeme.store.errors import MigrationError

#: Where the Alembic environment and revisions are.
MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"

#: Options for autogenerate, shared by the environment and the schema test.
COMPARE_OPTIONS: dict[str, Any] = {"compare_type": True, "compare_server_default": True}

# An arbitrary 64-bit key: concurrent start-ups on PostgreSQL migrate one at a time.
_PG_LOCK_KEY = 0x70687973656D65  # "physeme"


def alembic_config() -> Config:
    """An Alembic configuration that points at the packaged migrations."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    return config


def head_revision() -> str:
    """The newest revision this code knows."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise MigrationError(f"no migrations found in {MIGRATIONS_DIR}")
    return head


def current_revision(engine: Engine) -> str | None:
    """The revision the database is at, or None for a database never migrated."""
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def _known(script: ScriptDirectory, revision: str) -> bool:
    try:
        return script.get_revision(revision) is not None
    except CommandError:
        return False


def upgrade_to_head(engine: Engine) -> str:
    """Migrates the database to :func:`head_revision` (a no-op when it is already there).

    Safe to call from several processes starting at once: on PostgreSQL they take an
    advisory lock in turn; SQLite serialises the DDL transactions itself.

    Returns:
        The revision the database is at afterwards.

    Raises:
        MigrationError: The database is at a revision this code does not know (it was
            migrated by a newer release), or a migration failed.
    """
    script = ScriptDirectory.from_config(alembic_config())
    current = current_revision(engine)
    if current is not None and not _known(script, current):
        raise MigrationError(
            f"database is at revision {current}, unknown to this release (head: "
            f"{head_revision()}); upgrade physeme"
        )
    config = alembic_config()
    try:
        with engine.connect() as connection:
            if connection.dialect.name == "postgresql":
                connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": _PG_LOCK_KEY})
                connection.commit()
            try:
                config.attributes["connection"] = connection
                command.upgrade(config, "head")
                connection.commit()
            finally:
                if connection.dialect.name == "postgresql":
                    connection.rollback()
                    connection.execute(
                        text("SELECT pg_advisory_unlock(:key)"), {"key": _PG_LOCK_KEY}
                    )
                    connection.commit()
    except Exception as error:  # a failed DDL statement, whatever the driver calls it
        if isinstance(error, MigrationError):
            raise
        raise MigrationError(f"migrating the database failed: {error}") from error
    return head_revision()
