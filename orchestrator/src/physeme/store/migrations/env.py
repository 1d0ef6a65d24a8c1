"""Alembic environment: runs migrations on a connection handed over by
:func:`physeme.store.migrate.upgrade_to_head` (``config.attributes["connection"]``), or,
from the ``alembic`` command line (``orchestrator/alembic.ini``), on the database of
:class:`~physeme.store.settings.StoreSettings` (``PHYSEME_STORE_URL``).
"""

from __future__ import annotations

from alembic import context
from sqlalchemy.engine import Connection

from physeme.store.engine import make_engine
from physeme.store.migrate import COMPARE_OPTIONS
from physeme.store.models import Base


def _run(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        **COMPARE_OPTIONS,
    )
    with context.begin_transaction():
        context.run_migrations()


def main() -> None:
    """Runs the migrations online (this store has no offline SQL mode)."""
    if context.is_offline_mode():
        raise SystemExit("offline (--sql) migrations are not supported; run them on a database")
    connection = context.config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine()
    try:
        with engine.connect() as connection:
            _run(connection)
            connection.commit()
    finally:
        engine.dispose()


main()
