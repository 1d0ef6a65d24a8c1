"""Migrations: the migrated schema is exactly the models' schema, on both backends."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from physeme.store import (
    Base,
    MigrationError,
    current_revision,
    head_revision,
    upgrade_to_head,
)
from physeme.store.migrate import COMPARE_OPTIONS
from sqlalchemy import Engine, inspect, text


def test_migrated_schema_matches_the_models(engine: Engine) -> None:
    with engine.connect() as connection:
        context = MigrationContext.configure(connection, opts=COMPARE_OPTIONS)
        assert compare_metadata(context, Base.metadata) == []
    assert set(inspect(engine).get_table_names()) >= {
        t.name for t in Base.metadata.tables.values()
    }


def test_upgrade_is_a_no_op_at_head(engine: Engine) -> None:
    assert current_revision(engine) == head_revision()
    assert upgrade_to_head(engine) == head_revision()
    assert current_revision(engine) == head_revision()


def test_a_database_from_a_newer_release_is_refused(engine: Engine) -> None:
    head = head_revision()
    with engine.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = 'f00d'"))
    try:
        with pytest.raises(MigrationError, match="f00d"):
            upgrade_to_head(engine)
    finally:
        with engine.begin() as connection:
            connection.execute(
                text("UPDATE alembic_version SET version_num = :v"), {"v": head}
            )
