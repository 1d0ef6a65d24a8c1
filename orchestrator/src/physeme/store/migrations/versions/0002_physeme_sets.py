"""Physeme sets: versioned sets, their records and the one-row current-set pointer.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "physeme_sets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column(
            "version",
            sa.Integer(),
            nullable=False,
            comment="1, 2, 3, ... in the order the sets were built",
        ),
        sa.Column(
            "state",
            sa.Enum(
                "building",
                "validated",
                "current",
                "failed",
                "retired",
                name="physeme_set_state",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column(
            "input_hash",
            sa.String(length=64),
            nullable=False,
            comment="SHA-256 (hex) over the rebuild's inputs and options; equal hash, equal set",
        ),
        sa.Column(
            "source",
            sa.String(length=1024),
            nullable=False,
            comment="Where the inputs came from, e.g. 'store' or a folder",
        ),
        sa.Column(
            "source_job_ids",
            sa.JSON(),
            nullable=False,
            comment="Completed jobs whose frame results were read",
        ),
        sa.Column("options", sa.JSON(), nullable=False),
        sa.Column("record_count", sa.Integer(), nullable=False),
        sa.Column("take_count", sa.Integer(), nullable=False),
        sa.Column("phone_count", sa.Integer(), nullable=False, comment="Distinct labels"),
        sa.Column(
            "report",
            sa.JSON(),
            nullable=True,
            comment="Validation report (coverage, NaNs, residual bounds)",
        ),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("validated_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column(
            "switched_at",
            sa.DateTime(timezone=True),
            nullable=True,
            comment="Last time it became current",
        ),
        sa.Column("retired_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_physeme_sets")),
        sa.UniqueConstraint("version", name=op.f("uq_physeme_sets_version")),
    )
    op.create_index(
        op.f("ix_physeme_sets_input_hash"), "physeme_sets", ["input_hash"], unique=False
    )
    op.create_index(
        "uq_physeme_sets_one_current",
        "physeme_sets",
        ["state"],
        unique=True,
        sqlite_where=sa.text("state = 'current'"),
        postgresql_where=sa.text("state = 'current'"),
    )
    op.create_table(
        "physeme_current",
        sa.Column("id", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("set_id", sa.Integer(), nullable=False),
        sa.Column("switched_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("id = 1", name=op.f("ck_physeme_current_single_row")),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["physeme_sets.id"],
            name=op.f("fk_physeme_current_set_id_physeme_sets"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_physeme_current")),
    )
    op.create_table(
        "physeme_records",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("set_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False, comment="Order within the set"),
        sa.Column(
            "label", sa.String(length=8), nullable=False, comment="Festival phone code of the body"
        ),
        sa.Column("left_label", sa.String(length=8), nullable=True, comment="Previous phone"),
        sa.Column("right_label", sa.String(length=8), nullable=True, comment="Next phone"),
        sa.Column(
            "take",
            sa.String(length=400),
            nullable=False,
            comment="Name of the take it was cut from",
        ),
        sa.Column("take_id", sa.Integer(), nullable=True),
        sa.Column("rate_hz", sa.Float(), nullable=False, comment="Samples per second"),
        sa.Column("start_frame", sa.Integer(), nullable=False, comment="Take frame of sample 0"),
        sa.Column("sample_count", sa.Integer(), nullable=False),
        sa.Column("muscle_count", sa.Integer(), nullable=False),
        sa.Column("t0_s", sa.Float(), nullable=False, comment="Body start, seconds in the take"),
        sa.Column("t1_s", sa.Float(), nullable=False, comment="Body end, seconds in the take"),
        sa.Column("lead_in_s", sa.Float(), nullable=False),
        sa.Column("lead_out_s", sa.Float(), nullable=False),
        sa.Column(
            "activations",
            sa.LargeBinary(),
            nullable=False,
            comment="float32 LE, (sample_count, muscle_count)",
        ),
        sa.Column("jaw", sa.LargeBinary(), nullable=False, comment="float32 LE, (sample_count, 3)"),
        sa.Column(
            "head_linear_velocity",
            sa.LargeBinary(),
            nullable=False,
            comment="float32 LE, (sample_count, 3), m/s, head frame",
        ),
        sa.Column(
            "head_angular_velocity",
            sa.LargeBinary(),
            nullable=False,
            comment="float32 LE, (sample_count, 3), rad/s, head frame",
        ),
        sa.Column("has_head_motion", sa.Boolean(), nullable=False),
        sa.Column("quality", sa.Float(), nullable=False, comment="In [0, 1], 1 = perfect fit"),
        sa.Column("residual_rms_mm", sa.Float(), nullable=True),
        sa.Column("residual_max_mm", sa.Float(), nullable=True),
        sa.Column("failed_fraction", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["physeme_sets.id"],
            name=op.f("fk_physeme_records_set_id_physeme_sets"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["take_id"],
            ["takes.id"],
            name=op.f("fk_physeme_records_take_id_takes"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_physeme_records")),
        sa.UniqueConstraint("set_id", "position", name=op.f("uq_physeme_records_set_id_position")),
    )
    op.create_index(
        "ix_physeme_records_set_id_label",
        "physeme_records",
        ["set_id", "label"],
        unique=False,
    )


def downgrade() -> None:
    op.drop_index("ix_physeme_records_set_id_label", table_name="physeme_records")
    op.drop_table("physeme_records")
    op.drop_table("physeme_current")
    op.drop_index("uq_physeme_sets_one_current", table_name="physeme_sets")
    op.drop_index(op.f("ix_physeme_sets_input_hash"), table_name="physeme_sets")
    op.drop_table("physeme_sets")
