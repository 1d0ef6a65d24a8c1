"""Per-frame results: idempotent upserts and a job's progress summary."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, cast

import numpy.typing as npt
from sqlalchemy import Table, case, func, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from physeme.jobs.states import FrameStatus, JobState, utc_now
from physeme.store.errors import NotFoundError
from physeme.store.models import FrameResult, Job
from physeme.store.types import ACTIVATIONS_DTYPE, POSE_DTYPE, encode_array

#: Rows per INSERT statement of an upsert.
UPSERT_BATCH = 500


@dataclass(frozen=True)
class FrameRow:
    """One frame's result, as the job loop hands it to :func:`upsert_frame_results`.

    Attributes:
        job_id: The job.
        take_id: The take.
        frame: Frame index within the take, 0-based.
        status: Outcome of the solve.
        activations: Muscle activations, shape (muscle_count,), each in its muscle's range ([0, 1]; [−t, 1 − t] for a resting tone t); stored float32.
        jaw: Jaw parameters, shape (3,); stored float64.
        head_pose: Rigid head transform, shape (4, 4), metres; None if not solved.
        marker_rms_mm: RMS marker residual in mm; None for a failed frame.
        marker_max_mm: Largest marker residual in mm; None for a failed frame.
        lm_iterations: Levenberg-Marquardt iterations.
        newton_iterations: Newton iterations over all equilibrium solves of the frame.
        seconds: Wall time of the frame's solve.
        shard_id: The shard that solved it, if any.
    """

    job_id: int
    take_id: int
    frame: int
    status: FrameStatus
    activations: npt.ArrayLike
    jaw: npt.ArrayLike
    head_pose: npt.ArrayLike | None
    marker_rms_mm: float | None
    marker_max_mm: float | None
    lm_iterations: int
    newton_iterations: int
    seconds: float
    shard_id: int | None = None

    def to_values(self, committed_at: datetime) -> dict[str, Any]:
        """The row's column values, arrays encoded (ValueError on a bad shape or NaN)."""
        where = f"frame {self.frame} of take {self.take_id}"
        if self.frame < 0:
            raise ValueError(f"{where}: negative frame")
        for name, value in (
            ("marker_rms_mm", self.marker_rms_mm),
            ("marker_max_mm", self.marker_max_mm),
        ):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{where}: {name} must be finite and >= 0, got {value}")
        return {
            "job_id": self.job_id,
            "take_id": self.take_id,
            "frame": self.frame,
            "shard_id": self.shard_id,
            "status": FrameStatus(self.status).value,
            "activations": encode_array(
                self.activations, ACTIVATIONS_DTYPE, None, f"{where}: activations"
            ),
            "jaw": encode_array(self.jaw, POSE_DTYPE, (3,), f"{where}: jaw"),
            "head_pose": None
            if self.head_pose is None
            else encode_array(self.head_pose, POSE_DTYPE, (4, 4), f"{where}: head_pose"),
            "marker_rms_mm": self.marker_rms_mm,
            "marker_max_mm": self.marker_max_mm,
            "lm_iterations": self.lm_iterations,
            "newton_iterations": self.newton_iterations,
            "seconds": self.seconds,
            "committed_at": committed_at,
        }


_KEY = ("job_id", "take_id", "frame")


def upsert_frame_results(
    session: Session, rows: Iterable[FrameRow], *, now: datetime | None = None
) -> int:
    """Writes frame results; a frame already stored is overwritten with the new values.

    One ``INSERT ... ON CONFLICT (job_id, take_id, frame) DO UPDATE`` per batch, in the
    dialect of the session's database (SQLite or PostgreSQL), so a retried shard never
    duplicates a row and the last write wins. ``committed_at`` is set to ``now``.

    Objects of these frames already loaded in the session are not refreshed; load them
    again with ``populate_existing`` to see the new values.

    Args:
        session: The caller's session (not committed here).
        rows: The results; within one call a frame should appear once (else the last
            one wins on SQLite and PostgreSQL refuses the batch).
        now: The commit time to record (default: the current time).

    Returns:
        How many rows were written.

    Raises:
        ValueError: A row has a bad array shape or a non-finite value.
    """
    committed_at = now if now is not None else utc_now()
    values = [row.to_values(committed_at) for row in rows]
    if not values:
        return 0
    table = cast(Table, FrameResult.__table__)
    dialect = session.get_bind().dialect.name
    if dialect not in {"postgresql", "sqlite"}:
        raise NotImplementedError(f"upsert_frame_results: no upsert for {dialect}")
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    for start in range(0, len(values), UPSERT_BATCH):
        statement = insert(table)
        statement = statement.on_conflict_do_update(
            index_elements=list(_KEY),
            set_={name: statement.excluded[name] for name in values[0] if name not in _KEY},
        )
        session.execute(statement, values[start : start + UPSERT_BATCH])
    return len(values)


def list_frame_results(
    session: Session,
    job_id: int,
    *,
    take_id: int | None = None,
    start_frame: int = 0,
    limit: int = 1000,
) -> list[FrameResult]:
    """A job's results in (take, frame) order, optionally of one take from ``start_frame``."""
    statement = select(FrameResult).where(FrameResult.job_id == job_id)
    if take_id is not None:
        statement = statement.where(
            FrameResult.take_id == take_id, FrameResult.frame >= start_frame
        )
    statement = statement.order_by(FrameResult.take_id, FrameResult.frame).limit(limit)
    return list(session.scalars(statement.execution_options(populate_existing=True)))


@dataclass(frozen=True)
class ResidualStats:
    """Statistics of ``marker_rms_mm`` over a job's usable frames (not failed), in mm.

    Percentiles interpolate linearly between order statistics (numpy's default,
    PostgreSQL's ``percentile_cont``).
    """

    count: int
    mean: float
    p50: float
    p90: float
    max: float


@dataclass(frozen=True)
class JobProgress:
    """Where a job is.

    Attributes:
        job_id: The job.
        state: Its state.
        frames_total: Frames to commit (0 until the shards are planned).
        frames_done: Frames committed with a usable result (converged or not).
        frames_failed: Frames committed as failed.
        frames_remaining: ``frames_total - frames_done - frames_failed``, at least 0.
        residual: Marker residual statistics; None until a usable frame has one.
        frames_per_second: Recent commit rate; None when unknown.
        eta_seconds: Seconds to go at that rate; 0 when nothing remains; None when the
            rate is unknown or the job has stopped.
    """

    job_id: int
    state: JobState
    frames_total: int
    frames_done: int
    frames_failed: int
    frames_remaining: int
    residual: ResidualStats | None
    frames_per_second: float | None
    eta_seconds: float | None

    @property
    def fraction(self) -> float:
        """Share of frames committed (done or failed), in [0, 1]."""
        if self.frames_total <= 0:
            return 0.0
        return min(1.0, (self.frames_done + self.frames_failed) / self.frames_total)


def _residual_stats(session: Session, job_id: int) -> ResidualStats | None:
    usable = (
        FrameResult.job_id == job_id,
        FrameResult.status != FrameStatus.FAILED,
        FrameResult.marker_rms_mm.is_not(None),
    )
    count, mean, largest = session.execute(
        select(
            func.count(), func.avg(FrameResult.marker_rms_mm), func.max(FrameResult.marker_rms_mm)
        ).where(*usable)
    ).one()
    if not count:
        return None
    ordered = select(FrameResult.marker_rms_mm).where(*usable).order_by(FrameResult.marker_rms_mm)

    def percentile(q: float) -> float:
        position = q * (count - 1)
        below = math.floor(position)
        values = [
            float(v) for v in session.scalars(ordered.offset(below).limit(2)) if v is not None
        ]
        if len(values) == 1 or position == below:
            return float(values[0])
        return float(values[0] + (values[1] - values[0]) * (position - below))

    return ResidualStats(
        count=int(count),
        mean=float(mean),
        p50=percentile(0.5),
        p90=percentile(0.9),
        max=float(largest),
    )


def job_progress(
    session: Session,
    job_id: int,
    *,
    now: datetime | None = None,
    rate_window: timedelta = timedelta(minutes=5),
) -> JobProgress:
    """Summarises a job: frame counts, residual statistics, rate and ETA.

    The rate is the frames committed in the last ``rate_window`` divided by that window,
    or by the time since the job (re)started when that is shorter; so a job that stalls
    sees its rate fall and its ETA grow, and batched commits do not make the rate jump.

    Args:
        session: The caller's session.
        job_id: The job.
        now: The time to measure against (default: the current time).
        rate_window: How far back the rate looks.

    Raises:
        NotFoundError: No such job.
    """
    job = session.get(Job, job_id)
    if job is None:
        raise NotFoundError(f"job {job_id} not found")
    now = now if now is not None else utc_now()
    failed = FrameResult.status == FrameStatus.FAILED
    done, failed_count = session.execute(
        select(
            func.coalesce(func.sum(case((failed, 0), else_=1)), 0),
            func.coalesce(func.sum(case((failed, 1), else_=0)), 0),
        ).where(FrameResult.job_id == job_id)
    ).one()
    done, failed_count = int(done), int(failed_count)
    remaining = max(0, job.frames_total - done - failed_count)

    window_start = now - rate_window
    recent, first_recent = session.execute(
        select(func.count(), func.min(FrameResult.committed_at)).where(
            FrameResult.job_id == job_id, FrameResult.committed_at >= window_start
        )
    ).one()
    rate: float | None = None
    if recent:
        since = max(window_start, job.started_at or first_recent)
        elapsed = (now - since).total_seconds()
        if elapsed > 0:
            rate = recent / elapsed
    eta: float | None
    if remaining == 0 and job.frames_total > 0:
        eta = 0.0
    elif rate and not JobState(job.state).is_terminal():
        eta = remaining / rate
    else:
        eta = None
    return JobProgress(
        job_id=job.id,
        state=JobState(job.state),
        frames_total=job.frames_total,
        frames_done=done,
        frames_failed=failed_count,
        frames_remaining=remaining,
        residual=_residual_stats(session, job_id),
        frames_per_second=rate,
        eta_seconds=eta,
    )
