"""Phone labels with takes: the timeline a capture was imported with.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("takes") as batch:
        batch.add_column(
            sa.Column(
                "phones",
                sa.JSON(),
                nullable=True,
                comment="Phone timeline [{phone, start_s, end_s}], seconds from frame 0; "
                "null: none",
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("takes") as batch:
        batch.drop_column("phones")
