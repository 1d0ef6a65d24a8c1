"""Initial schema: models, captures, takes, jobs, shards, frame results, API tokens.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False, comment="Who or what holds it"),
        sa.Column(
            "role",
            sa.Enum(
                "viewer",
                "submitter",
                "admin",
                name="token_role",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column("secret_sha256", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_tokens")),
        sa.UniqueConstraint("secret_sha256", name=op.f("uq_api_tokens_secret_sha256")),
    )
    op.create_table(
        "captures",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column(
            "content_hash",
            sa.String(length=64),
            nullable=False,
            comment="SHA-256 (hex) over the takes' content hashes",
        ),
        sa.Column(
            "path", sa.String(length=1024), nullable=False, comment="Folder of the imported capture"
        ),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_captures")),
        sa.UniqueConstraint("content_hash", name=op.f("uq_captures_content_hash")),
    )
    op.create_table(
        "models",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column(
            "content_hash",
            sa.String(length=64),
            nullable=False,
            comment="SHA-256 (hex) of the model file's bytes",
        ),
        sa.Column(
            "path", sa.String(length=1024), nullable=False, comment="Where the model file is"
        ),
        sa.Column("node_count", sa.Integer(), nullable=False),
        sa.Column("element_count", sa.Integer(), nullable=False),
        sa.Column("muscle_count", sa.Integer(), nullable=False),
        sa.Column("marker_count", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_models")),
        sa.UniqueConstraint("content_hash", name=op.f("uq_models_content_hash")),
    )
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column(
            "kind",
            sa.String(length=32),
            nullable=False,
            comment="What the job does, e.g. 'inverse'",
        ),
        sa.Column(
            "state",
            sa.Enum(
                "pending",
                "running",
                "completed",
                "failed",
                "cancelled",
                "crashed",
                name="job_state",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column(
            "idempotency_key",
            sa.String(length=200),
            nullable=False,
            comment="Client-chosen; a repeated submission returns the job",
        ),
        sa.Column(
            "request_hash",
            sa.String(length=64),
            nullable=False,
            comment="SHA-256 of the submission, to tell a replay from a reuse",
        ),
        sa.Column("model_id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=True),
        sa.Column("options", sa.JSON(), nullable=False),
        sa.Column(
            "frames_total",
            sa.Integer(),
            nullable=False,
            comment="Frames to commit (set when the shards are planned)",
        ),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["capture_id"],
            ["captures.id"],
            name=op.f("fk_jobs_capture_id_captures"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["model_id"], ["models.id"], name=op.f("fk_jobs_model_id_models"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_jobs")),
        sa.UniqueConstraint("idempotency_key", name=op.f("uq_jobs_idempotency_key")),
    )
    op.create_index(op.f("ix_jobs_state_created_at"), "jobs", ["state", "created_at"], unique=False)
    op.create_table(
        "takes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column(
            "path", sa.String(length=1024), nullable=False, comment="Where the take's arrays are"
        ),
        sa.Column("frame_count", sa.Integer(), nullable=False),
        sa.Column("rate_hz", sa.Float(), nullable=False, comment="Capture rate, frames per second"),
        sa.Column("marker_count", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["capture_id"],
            ["captures.id"],
            name=op.f("fk_takes_capture_id_captures"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_takes")),
        sa.UniqueConstraint("capture_id", "name", name=op.f("uq_takes_capture_id_name")),
    )
    op.create_index(op.f("ix_takes_content_hash"), "takes", ["content_hash"], unique=False)
    op.create_table(
        "job_takes",
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("take_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_job_takes_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["take_id"], ["takes.id"], name=op.f("fk_job_takes_take_id_takes"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("job_id", "take_id", name=op.f("pk_job_takes")),
    )
    op.create_table(
        "shards",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False, comment="Index in the job's plan"),
        sa.Column("take_id", sa.Integer(), nullable=False),
        sa.Column(
            "solve_start", sa.Integer(), nullable=False, comment="First frame solved (burn-in)"
        ),
        sa.Column("commit_start", sa.Integer(), nullable=False, comment="First frame committed"),
        sa.Column("end_frame", sa.Integer(), nullable=False, comment="One past the last frame"),
        sa.Column("estimated_cost", sa.Float(), nullable=False),
        sa.Column(
            "state",
            sa.Enum(
                "pending",
                "running",
                "completed",
                "failed",
                "cancelled",
                name="shard_state",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column("attempts", sa.Integer(), nullable=False, comment="Times it was claimed"),
        sa.Column(
            "last_committed_frame",
            sa.Integer(),
            nullable=True,
            comment="Highest frame committed so far; a retry resumes after it",
        ),
        sa.Column("worker_id", sa.String(length=200), nullable=True, comment="Last claimer"),
        sa.Column("claimed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.CheckConstraint(
            "0 <= solve_start AND solve_start <= commit_start AND commit_start < end_frame",
            name=op.f("ck_shards_frame_range"),
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_shards_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["take_id"], ["takes.id"], name=op.f("fk_shards_take_id_takes"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_shards")),
        sa.UniqueConstraint("job_id", "position", name=op.f("uq_shards_job_id_position")),
    )
    op.create_index(op.f("ix_shards_job_id_state"), "shards", ["job_id", "state"], unique=False)
    op.create_table(
        "frame_results",
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("take_id", sa.Integer(), nullable=False),
        sa.Column("frame", sa.Integer(), nullable=False, comment="Frame of the take"),
        sa.Column("shard_id", sa.Integer(), nullable=True),
        sa.Column(
            "status",
            sa.Enum(
                "converged",
                "not_converged",
                "failed",
                name="frame_status",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column(
            "activations",
            sa.LargeBinary(),
            nullable=False,
            comment="Muscle activations: float32 LE, (muscle_count,), in [0, 1]",
        ),
        sa.Column(
            "jaw", sa.LargeBinary(), nullable=False, comment="Jaw parameters: float64 LE, (3,)"
        ),
        sa.Column(
            "head_pose",
            sa.LargeBinary(),
            nullable=True,
            comment="Rigid head transform: float64 LE, (4, 4) row-major, metres",
        ),
        sa.Column("marker_rms_mm", sa.Float(), nullable=True, comment="RMS marker residual, mm"),
        sa.Column("marker_max_mm", sa.Float(), nullable=True, comment="Largest residual, mm"),
        sa.Column(
            "lm_iterations", sa.Integer(), nullable=False, comment="Levenberg-Marquardt steps"
        ),
        sa.Column(
            "newton_iterations", sa.Integer(), nullable=False, comment="Newton steps, all solves"
        ),
        sa.Column("seconds", sa.Float(), nullable=False, comment="Wall time of the frame's solve"),
        sa.Column("committed_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_frame_results_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["shard_id"],
            ["shards.id"],
            name=op.f("fk_frame_results_shard_id_shards"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["take_id"],
            ["takes.id"],
            name=op.f("fk_frame_results_take_id_takes"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("job_id", "take_id", "frame", name=op.f("pk_frame_results")),
    )
    op.create_index(
        op.f("ix_frame_results_job_id_committed_at"),
        "frame_results",
        ["job_id", "committed_at"],
        unique=False,
    )
    op.create_index(
        op.f("ix_frame_results_job_id_marker_rms_mm"),
        "frame_results",
        ["job_id", "marker_rms_mm"],
        unique=False,
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_frame_results_job_id_marker_rms_mm"), table_name="frame_results")
    op.drop_index(op.f("ix_frame_results_job_id_committed_at"), table_name="frame_results")
    op.drop_table("frame_results")
    op.drop_index(op.f("ix_shards_job_id_state"), table_name="shards")
    op.drop_table("shards")
    op.drop_table("job_takes")
    op.drop_index(op.f("ix_takes_content_hash"), table_name="takes")
    op.drop_table("takes")
    op.drop_index(op.f("ix_jobs_state_created_at"), table_name="jobs")
    op.drop_table("jobs")
    op.drop_table("models")
    op.drop_table("captures")
    op.drop_table("api_tokens")
