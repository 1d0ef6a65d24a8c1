"""The store's tables: typed SQLAlchemy 2 declarative models.

Every timestamp is timezone-aware UTC (:class:`~physeme.store.types.UTCDateTime`), set by
Python (not the server) so both backends agree and tests can reason about them. States
are stored as their string values with a CHECK constraint (no native enum types: a new
state only changes the constraint, the same way on both backends). ``Job`` and ``Shard`` carry a version
counter: a write based on a stale read (say, the API cancels a job the job loop has just
completed) fails with ``sqlalchemy.orm.exc.StaleDataError`` instead of silently winning.

Frame arrays are raw little-endian bytes (see the column docs), decoded by the ``*_array``
helpers; shapes are fixed by the face model (``Model.muscle_count``).
"""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Column,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from physeme.jobs.states import FrameStatus, JobState, ShardState, utc_now
from physeme.store.types import ACTIVATIONS_DTYPE, POSE_DTYPE, UTCDateTime, decode_array

#: dtype of every array column of :class:`PhysemeRecord`: float32, little-endian.
PHYSEME_DTYPE = ACTIVATIONS_DTYPE

#: Constraint names that Alembic can find again (and that PostgreSQL and SQLite agree on).
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: Length of a hex SHA-256 digest.
SHA256_HEX = 64


class TokenRole(enum.StrEnum):
    """What an API token may do; each role includes the ones before it."""

    VIEWER = "viewer"
    SUBMITTER = "submitter"
    ADMIN = "admin"

    def allows(self, needed: TokenRole) -> bool:
        """True if this role includes ``needed`` (admin ⊃ submitter ⊃ viewer)."""
        order = list(TokenRole)
        return order.index(self) >= order.index(needed)


def _state_enum(enum_class: type[enum.StrEnum], name: str) -> Enum:
    return Enum(
        enum_class,
        name=name,
        native_enum=False,
        create_constraint=True,
        length=16,
        values_callable=lambda members: [m.value for m in members],
        validate_strings=True,
    )


class Base(DeclarativeBase):
    """Declarative base of every store table."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        datetime: UTCDateTime(),
        dict[str, Any]: JSON,
    }


class Model(Base):
    """A simulation-ready face model (the output of the model builder)."""

    __tablename__ = "models"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(
        String(SHA256_HEX), unique=True, comment="SHA-256 (hex) of the model file's bytes"
    )
    path: Mapped[str] = mapped_column(String(1024), comment="Where the model file is")
    node_count: Mapped[int] = mapped_column(Integer)
    element_count: Mapped[int] = mapped_column(Integer)
    muscle_count: Mapped[int] = mapped_column(Integer)
    marker_count: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class Capture(Base):
    """An imported capture session: a set of takes."""

    __tablename__ = "captures"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(
        String(SHA256_HEX), unique=True, comment="SHA-256 (hex) over the takes' content hashes"
    )
    path: Mapped[str] = mapped_column(String(1024), comment="Folder of the imported capture")
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    takes: Mapped[list[Take]] = relationship(
        back_populates="capture", cascade="all, delete-orphan", order_by="Take.id"
    )


class Take(Base):
    """One take of a capture: marker trajectories (and audio) as arrays on disk."""

    __tablename__ = "takes"
    __table_args__ = (UniqueConstraint("capture_id", "name"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(String(SHA256_HEX), index=True)
    path: Mapped[str] = mapped_column(String(1024), comment="Where the take's arrays are")
    frame_count: Mapped[int] = mapped_column(Integer)
    rate_hz: Mapped[float] = mapped_column(Float, comment="Capture rate, frames per second")
    marker_count: Mapped[int] = mapped_column(Integer)
    phones: Mapped[list[dict[str, Any]] | None] = mapped_column(
        JSON,
        default=None,
        comment="Phone timeline [{phone, start_s, end_s}], seconds from frame 0; null: none",
    )

    capture: Mapped[Capture] = relationship(back_populates="takes")


job_takes = Table(
    "job_takes",
    Base.metadata,
    Column("job_id", ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    Column("take_id", ForeignKey("takes.id", ondelete="RESTRICT"), primary_key=True),
)


class Job(Base):
    """A submitted job (today: an inverse solve of some takes with one model)."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_state_created_at", "state", "created_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), comment="What the job does, e.g. 'inverse'")
    state: Mapped[JobState] = mapped_column(
        _state_enum(JobState, "job_state"), default=JobState.PENDING
    )
    idempotency_key: Mapped[str] = mapped_column(
        String(200), unique=True, comment="Client-chosen; a repeated submission returns the job"
    )
    request_hash: Mapped[str] = mapped_column(
        String(SHA256_HEX), comment="SHA-256 of the submission, to tell a replay from a reuse"
    )
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="RESTRICT"))
    capture_id: Mapped[int | None] = mapped_column(ForeignKey("captures.id", ondelete="RESTRICT"))
    options: Mapped[dict[str, Any]] = mapped_column(default=dict)
    frames_total: Mapped[int] = mapped_column(
        Integer, default=0, comment="Frames to commit (set when the shards are planned)"
    )
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    updated_at: Mapped[datetime] = mapped_column(default=utc_now, onupdate=utc_now)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    version: Mapped[int] = mapped_column(Integer)

    model: Mapped[Model] = relationship()
    capture: Mapped[Capture | None] = relationship()
    takes: Mapped[list[Take]] = relationship(secondary=job_takes, order_by="Take.id")
    shards: Mapped[list[Shard]] = relationship(
        back_populates="job",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="Shard.position",
    )

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012 (read once by the mapper)


class Shard(Base):
    """A contiguous frame range of one take of a job; see :mod:`physeme.jobs.planner`.

    The worker solves ``[solve_start, end)`` in order and commits ``[commit_start, end)``;
    the frames before ``commit_start`` are burn-in (another shard commits them).
    """

    __tablename__ = "shards"
    __table_args__ = (
        UniqueConstraint("job_id", "position"),
        Index("ix_shards_job_id_state", "job_id", "state"),
        CheckConstraint(
            "0 <= solve_start AND solve_start <= commit_start AND commit_start < end_frame",
            name="frame_range",
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer, comment="Index in the job's plan")
    take_id: Mapped[int] = mapped_column(ForeignKey("takes.id", ondelete="RESTRICT"))
    solve_start: Mapped[int] = mapped_column(Integer, comment="First frame solved (burn-in)")
    commit_start: Mapped[int] = mapped_column(Integer, comment="First frame committed")
    end: Mapped[int] = mapped_column("end_frame", Integer, comment="One past the last frame")
    estimated_cost: Mapped[float] = mapped_column(Float, default=0.0)
    state: Mapped[ShardState] = mapped_column(
        _state_enum(ShardState, "shard_state"), default=ShardState.PENDING
    )
    attempts: Mapped[int] = mapped_column(Integer, default=0, comment="Times it was claimed")
    last_committed_frame: Mapped[int | None] = mapped_column(
        Integer, comment="Highest frame committed so far; a retry resumes after it"
    )
    worker_id: Mapped[str | None] = mapped_column(String(200), comment="Last claimer")
    claimed_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    error: Mapped[str | None] = mapped_column(Text)
    version: Mapped[int] = mapped_column(Integer)

    job: Mapped[Job] = relationship(back_populates="shards")
    take: Mapped[Take] = relationship()

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012 (read once by the mapper)

    @property
    def resume_frame(self) -> int:
        """First frame still to commit: after ``last_committed_frame``, or ``commit_start``."""
        if self.last_committed_frame is None:
            return self.commit_start
        return max(self.commit_start, self.last_committed_frame + 1)


class FrameResult(Base):
    """The inverse solution of one frame of one take in one job (one row, ever).

    ``(job_id, take_id, frame)`` is the primary key: results are written with an upsert,
    so a retried shard overwrites rather than duplicates.
    """

    __tablename__ = "frame_results"
    __table_args__ = (
        Index("ix_frame_results_job_id_committed_at", "job_id", "committed_at"),
        Index("ix_frame_results_job_id_marker_rms_mm", "job_id", "marker_rms_mm"),
    )

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    take_id: Mapped[int] = mapped_column(
        ForeignKey("takes.id", ondelete="RESTRICT"), primary_key=True
    )
    frame: Mapped[int] = mapped_column(Integer, primary_key=True, comment="Frame of the take")
    shard_id: Mapped[int | None] = mapped_column(ForeignKey("shards.id", ondelete="SET NULL"))
    status: Mapped[FrameStatus] = mapped_column(_state_enum(FrameStatus, "frame_status"))
    activations: Mapped[bytes] = mapped_column(
        LargeBinary,
        comment="Muscle activations: float32 LE, (muscle_count,), each in its muscle's range "
        "([0, 1]; [-t, 1 - t] for a resting tone t)",
    )
    jaw: Mapped[bytes] = mapped_column(LargeBinary, comment="Jaw parameters: float64 LE, (3,)")
    head_pose: Mapped[bytes | None] = mapped_column(
        LargeBinary, comment="Rigid head transform: float64 LE, (4, 4) row-major, metres"
    )
    marker_rms_mm: Mapped[float | None] = mapped_column(Float, comment="RMS marker residual, mm")
    marker_max_mm: Mapped[float | None] = mapped_column(Float, comment="Largest residual, mm")
    lm_iterations: Mapped[int] = mapped_column(Integer, comment="Levenberg-Marquardt steps")
    newton_iterations: Mapped[int] = mapped_column(Integer, comment="Newton steps, all solves")
    seconds: Mapped[float] = mapped_column(Float, comment="Wall time of the frame's solve")
    committed_at: Mapped[datetime] = mapped_column(default=utc_now)

    def activations_array(self) -> npt.NDArray[np.float32]:
        """Activations as a float32 array, shape (muscle_count,)."""
        return decode_array(self.activations, ACTIVATIONS_DTYPE)

    def jaw_array(self) -> npt.NDArray[np.float64]:
        """Jaw parameters as a float64 array, shape (3,)."""
        return decode_array(self.jaw, POSE_DTYPE, (3,))

    def head_pose_array(self) -> npt.NDArray[np.float64] | None:
        """Head transform as a float64 array, shape (4, 4), or None if not solved."""
        return None if self.head_pose is None else decode_array(self.head_pose, POSE_DTYPE, (4, 4))


class ApiToken(Base):
    """A bearer token for the REST API. Only the SHA-256 of its secret is stored."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), comment="Who or what holds it")
    role: Mapped[TokenRole] = mapped_column(_state_enum(TokenRole, "token_role"))
    secret_sha256: Mapped[str] = mapped_column(String(SHA256_HEX), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    revoked_at: Mapped[datetime | None]

    @property
    def is_active(self) -> bool:
        """True until the token is revoked."""
        return self.revoked_at is None


class PhysemeSetState(enum.StrEnum):
    """Where a physeme set is in its life.

    ``building`` (records being written) → ``validated`` or ``failed``; ``validated`` ↔
    ``current`` (exactly one set is current once any set was switched in; the one it
    replaces goes back to ``validated`` and can be switched in again); ``validated`` →
    ``retired`` (outside the kept window: its records are deleted, its row and report
    stay). A ``failed`` set outside the window keeps its state and report but loses its
    records.
    """

    BUILDING = "building"
    VALIDATED = "validated"
    CURRENT = "current"
    FAILED = "failed"
    RETIRED = "retired"


class PhysemeSet(Base):
    """One version of the physeme store: every physeme cut from one rebuild's inputs.

    Which set is current is recorded twice, on purpose: the one-row
    :class:`PhysemeCurrent` pointer is what readers join against (one row, flipped by
    one statement), and ``state = 'current'`` is bookkeeping written in the same
    transaction, guarded by a partial unique index so that two sets can never both be
    marked current.
    """

    __tablename__ = "physeme_sets"
    __table_args__ = (
        Index(
            "uq_physeme_sets_one_current",
            "state",
            unique=True,
            sqlite_where=text("state = 'current'"),
            postgresql_where=text("state = 'current'"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    version: Mapped[int] = mapped_column(
        Integer, unique=True, comment="1, 2, 3, ... in the order the sets were built"
    )
    state: Mapped[PhysemeSetState] = mapped_column(
        _state_enum(PhysemeSetState, "physeme_set_state"), default=PhysemeSetState.BUILDING
    )
    input_hash: Mapped[str] = mapped_column(
        String(SHA256_HEX),
        index=True,
        comment="SHA-256 (hex) over the rebuild's inputs and options; equal hash, equal set",
    )
    source: Mapped[str] = mapped_column(
        String(1024), comment="Where the inputs came from, e.g. 'store' or a folder"
    )
    source_job_ids: Mapped[list[int]] = mapped_column(
        JSON, default=list, comment="Completed jobs whose frame results were read"
    )
    options: Mapped[dict[str, Any]] = mapped_column(default=dict)
    record_count: Mapped[int] = mapped_column(Integer, default=0)
    take_count: Mapped[int] = mapped_column(Integer, default=0)
    phone_count: Mapped[int] = mapped_column(Integer, default=0, comment="Distinct labels")
    report: Mapped[dict[str, Any] | None] = mapped_column(
        JSON, comment="Validation report (coverage, NaNs, residual bounds)"
    )
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    validated_at: Mapped[datetime | None]
    switched_at: Mapped[datetime | None] = mapped_column(comment="Last time it became current")
    retired_at: Mapped[datetime | None]


class PhysemeRecord(Base):
    """One physeme of a set (see :class:`physeme.physemes.Physeme` for the fields).

    Arrays are raw float32 little-endian bytes, row-major, ``sample_count`` rows.
    """

    __tablename__ = "physeme_records"
    __table_args__ = (
        UniqueConstraint("set_id", "position"),
        Index("ix_physeme_records_set_id_label", "set_id", "label"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    set_id: Mapped[int] = mapped_column(ForeignKey("physeme_sets.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer, comment="Order within the set")
    label: Mapped[str] = mapped_column(String(8), comment="Festival phone code of the body")
    left_label: Mapped[str | None] = mapped_column(String(8), comment="Previous phone")
    right_label: Mapped[str | None] = mapped_column(String(8), comment="Next phone")
    take: Mapped[str] = mapped_column(String(400), comment="Name of the take it was cut from")
    take_id: Mapped[int | None] = mapped_column(ForeignKey("takes.id", ondelete="SET NULL"))
    rate_hz: Mapped[float] = mapped_column(Float, comment="Samples per second")
    start_frame: Mapped[int] = mapped_column(Integer, comment="Take frame of sample 0")
    sample_count: Mapped[int] = mapped_column(Integer)
    muscle_count: Mapped[int] = mapped_column(Integer)
    t0_s: Mapped[float] = mapped_column(Float, comment="Body start, seconds in the take")
    t1_s: Mapped[float] = mapped_column(Float, comment="Body end, seconds in the take")
    lead_in_s: Mapped[float] = mapped_column(Float)
    lead_out_s: Mapped[float] = mapped_column(Float)
    activations: Mapped[bytes] = mapped_column(
        LargeBinary, comment="float32 LE, (sample_count, muscle_count)"
    )
    jaw: Mapped[bytes] = mapped_column(LargeBinary, comment="float32 LE, (sample_count, 3)")
    head_linear_velocity: Mapped[bytes] = mapped_column(
        LargeBinary, comment="float32 LE, (sample_count, 3), m/s, head frame"
    )
    head_angular_velocity: Mapped[bytes] = mapped_column(
        LargeBinary, comment="float32 LE, (sample_count, 3), rad/s, head frame"
    )
    has_head_motion: Mapped[bool] = mapped_column(Boolean)
    quality: Mapped[float] = mapped_column(Float, comment="In [0, 1], 1 = perfect fit")
    residual_rms_mm: Mapped[float | None] = mapped_column(Float)
    residual_max_mm: Mapped[float | None] = mapped_column(Float)
    failed_fraction: Mapped[float] = mapped_column(Float)

    def array(self, name: str) -> npt.NDArray[np.float32]:
        """One of the array columns decoded: (sample_count, muscle_count) or (sample_count, 3)."""
        width = self.muscle_count if name == "activations" else 3
        data: bytes = getattr(self, name)
        return decode_array(data, PHYSEME_DTYPE, (self.sample_count, width))


class PhysemeCurrent(Base):
    """The one-row pointer to the current physeme set (absent until the first switch)."""

    __tablename__ = "physeme_current"
    __table_args__ = (CheckConstraint("id = 1", name="single_row"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    set_id: Mapped[int] = mapped_column(ForeignKey("physeme_sets.id", ondelete="RESTRICT"))
    switched_at: Mapped[datetime] = mapped_column(default=utc_now)
