"""Frame activations lie in each muscle's range, not always [0, 1]: a muscle with a
resting tone t may relax below it (its activation in [−t, 1 − t]).

Only the column's comment changes (databases that keep comments, e.g. PostgreSQL).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-24
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

OLD = "Muscle activations: float32 LE, (muscle_count,), in [0, 1]"
NEW = (
    "Muscle activations: float32 LE, (muscle_count,), each in its muscle's range "
    "([0, 1]; [-t, 1 - t] for a resting tone t)"
)


def _comment(new: str, old: str) -> None:
    with op.batch_alter_table("frame_results") as batch:
        batch.alter_column(
            "activations",
            existing_type=sa.LargeBinary(),
            existing_nullable=False,
            comment=new,
            existing_comment=old,
        )


def upgrade() -> None:
    _comment(NEW, OLD)


def downgrade() -> None:
    _comment(OLD, NEW)
