"""Jobs in the store: idempotent submission, look-up and listing, shard creation.

State changes are not here: they go through :func:`physeme.jobs.transition` on a job
loaded from this module, and the caller commits.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from physeme.jobs.planner import PlannedShard
from physeme.jobs.states import JobState, ShardState, transition
from physeme.store._util import insert_or_get
from physeme.store.catalog import get_capture, get_model, get_takes
from physeme.store.errors import IdempotencyConflictError, NotFoundError, StoreError
from physeme.store.models import Job, Shard
from physeme.store.shards import list_shards, release_shard

#: Longest idempotency key accepted (the column's width).
MAX_IDEMPOTENCY_KEY = 200


def _request_hash(
    kind: str,
    model_id: int,
    capture_id: int | None,
    take_ids: Sequence[int],
    options: dict[str, Any],
) -> str:
    canonical = json.dumps(
        {
            "kind": kind,
            "model": model_id,
            "capture": capture_id,
            "takes": sorted(take_ids),
            "options": options,
        },
        sort_keys=True,
        separators=(",", ":"),
        default=str,
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


def create_job(
    session: Session,
    *,
    idempotency_key: str,
    kind: str,
    model_id: int,
    take_ids: Sequence[int],
    capture_id: int | None = None,
    options: dict[str, Any] | None = None,
) -> tuple[Job, bool]:
    """Submits a job, or returns the job already submitted under ``idempotency_key``.

    Race-safe: two sessions submitting the same key at once get the same job; the unique
    constraint on ``jobs.idempotency_key`` decides (inside a savepoint), not a read
    before the write. The new job is ``pending`` with no shards (see :func:`create_shards`).

    Args:
        session: The caller's session (not committed here).
        idempotency_key: Chosen by the client, 1 to 200 characters.
        kind: What the job does, e.g. ``"inverse"``.
        model_id: The face model.
        take_ids: The takes to solve, at least one; with ``capture_id``, all of its takes.
        capture_id: The capture the takes come from, if the job is about one capture.
        options: Solver options, JSON-serialisable; part of the submission's identity.

    Returns:
        ``(job, created)``: ``created`` is False for a replay of an earlier submission.

    Raises:
        ValueError: The key is empty or too long, or no takes are given.
        NotFoundError: The model, capture or a take does not exist.
        StoreError: A take is not part of ``capture_id``.
        IdempotencyConflictError: The key was used for a different submission.
    """
    if not 0 < len(idempotency_key) <= MAX_IDEMPOTENCY_KEY:
        raise ValueError(f"idempotency key must have 1 to {MAX_IDEMPOTENCY_KEY} characters")
    if not take_ids:
        raise ValueError("a job needs at least one take")
    options = dict(options or {})
    request_hash = _request_hash(kind, model_id, capture_id, take_ids, options)

    def existing() -> Job | None:
        return session.scalars(select(Job).where(Job.idempotency_key == idempotency_key)).first()

    replay = existing()
    if replay is None:
        model = get_model(session, model_id)
        takes = get_takes(session, list(dict.fromkeys(take_ids)))
        capture = get_capture(session, capture_id) if capture_id is not None else None
        if capture is not None:
            strays = [t.id for t in takes if t.capture_id != capture.id]
            if strays:
                raise StoreError(f"take(s) {strays} are not part of capture {capture.id}")
        job = Job(
            kind=kind,
            state=JobState.PENDING,
            idempotency_key=idempotency_key,
            request_hash=request_hash,
            model=model,
            capture=capture,
            takes=takes,
            options=options,
        )
        job, created = insert_or_get(session, job, existing)
        if created:
            return job, True
        replay = job
    if replay.request_hash != request_hash:
        raise IdempotencyConflictError(
            f"idempotency key {idempotency_key!r} was already used for job {replay.id} "
            "with different parameters"
        )
    return replay, False


def get_job(session: Session, job_id: int, *, for_update: bool = False) -> Job:
    """The job with this id, or NotFoundError.

    Args:
        for_update: Lock the row until the transaction ends (PostgreSQL ``FOR NO KEY
            UPDATE``; SQLite transactions already hold the database's write lock) and
            refresh the object from it. Not ``FOR UPDATE``: that also blocks the key-share
            locks that inserting a frame or shard row referencing the job takes, so a
            cancel (job, then its shards) and a worker committing a frame (its shard,
            then the frame's foreign key on the job) deadlocked.
    """
    statement = select(Job).where(Job.id == job_id)
    if for_update:
        statement = statement.with_for_update(key_share=True).execution_options(
            populate_existing=True
        )
    job = session.scalars(statement).first()
    if job is None:
        raise NotFoundError(f"job {job_id} not found")
    return job


def get_job_by_key(session: Session, idempotency_key: str) -> Job | None:
    """The job submitted under this idempotency key, if any."""
    return session.scalars(select(Job).where(Job.idempotency_key == idempotency_key)).first()


@dataclass(frozen=True)
class JobFilter:
    """Which jobs to list; every field that is set must match.

    Attributes:
        states: Any of these states.
        kind: This kind.
        model_id: Jobs of this face model.
        created_after: Created at or after this time (aware).
        created_before: Created before this time (aware).
    """

    states: Collection[JobState] = field(default_factory=tuple)
    kind: str | None = None
    model_id: int | None = None
    created_after: datetime | None = None
    created_before: datetime | None = None

    def apply(self, statement: Select[Any]) -> Select[Any]:
        """Adds this filter's WHERE clauses to a statement over ``jobs``."""
        if self.states:
            statement = statement.where(Job.state.in_(list(self.states)))
        if self.kind is not None:
            statement = statement.where(Job.kind == self.kind)
        if self.model_id is not None:
            statement = statement.where(Job.model_id == self.model_id)
        if self.created_after is not None:
            statement = statement.where(Job.created_at >= self.created_after)
        if self.created_before is not None:
            statement = statement.where(Job.created_at < self.created_before)
        return statement


@dataclass(frozen=True)
class JobPage:
    """One page of jobs, newest first.

    Attributes:
        items: The jobs.
        next_cursor: Pass as ``cursor`` for the next page; None on the last page.
    """

    items: list[Job]
    next_cursor: int | None


#: Most jobs one page may hold.
MAX_PAGE = 500


def list_jobs(
    session: Session,
    where: JobFilter | None = None,
    *,
    limit: int = 50,
    cursor: int | None = None,
) -> JobPage:
    """Lists jobs newest first, a page at a time (keyset pagination on the id).

    Args:
        where: Which jobs; default all.
        limit: Jobs per page, 1 to :data:`MAX_PAGE`.
        cursor: ``next_cursor`` of the previous page; None for the first page.

    Raises:
        ValueError: ``limit`` out of range.
    """
    if not 1 <= limit <= MAX_PAGE:
        raise ValueError(f"limit must be between 1 and {MAX_PAGE}, got {limit}")
    statement = (where or JobFilter()).apply(select(Job))
    if cursor is not None:
        statement = statement.where(Job.id < cursor)
    rows = list(session.scalars(statement.order_by(Job.id.desc()).limit(limit + 1)))
    more = len(rows) > limit
    items = rows[:limit]
    return JobPage(items=items, next_cursor=items[-1].id if more else None)


def count_jobs(session: Session, where: JobFilter | None = None) -> int:
    """How many jobs match ``where``."""
    statement = (where or JobFilter()).apply(select(func.count()).select_from(Job))
    return int(session.scalar(statement) or 0)


def create_shards(session: Session, job: Job, plan: Sequence[PlannedShard[int]]) -> list[Shard]:
    """Stores a job's shard plan (keyed by take id) and sets ``job.frames_total``.

    Args:
        job: A job without shards.
        plan: From :func:`physeme.jobs.plan_shards` over ``{take.id: take.frame_count}``
            of the job's takes.

    Raises:
        StoreError: The job already has shards, or the plan names a take the job does
            not have or frames beyond a take's end.
    """
    if session.scalar(select(func.count()).select_from(Shard).where(Shard.job_id == job.id)):
        raise StoreError(f"job {job.id} already has shards")
    takes = {t.id: t for t in job.takes}
    shards: list[Shard] = []
    for planned in plan:
        take = takes.get(planned.take)
        if take is None:
            raise StoreError(f"shard plan names take {planned.take}, not part of job {job.id}")
        if planned.end > take.frame_count:
            raise StoreError(
                f"shard plan goes to frame {planned.end} of take {take.id}, which has "
                f"{take.frame_count} frames"
            )
        shards.append(
            Shard(
                job=job,
                position=planned.index,
                take_id=take.id,
                solve_start=planned.solve_start,
                commit_start=planned.commit_start,
                end=planned.end,
                estimated_cost=planned.estimated_cost,
            )
        )
    session.add_all(shards)
    job.frames_total = sum(p.commit_frames for p in plan)
    session.flush()
    return shards


def mark_interrupted_jobs(session: Session, *, reason: str, max_attempts: int) -> list[Job]:
    """Marks every running job crashed and releases its running shards; for start-up.

    Call it when the orchestrator starts (it is the only one, so nothing can still be
    running): each ``running`` job goes to ``crashed`` and each of its ``running``
    shards back to ``pending`` (or ``failed``, if it has had ``max_attempts``). Resume a
    job with ``transition(job, JobState.RUNNING)``; its shards then resume after their
    last committed frames.

    Returns:
        The jobs marked crashed, in id order.
    """
    jobs = list(
        session.scalars(
            select(Job).where(Job.state == JobState.RUNNING).order_by(Job.id).with_for_update()
        )
    )
    for job in jobs:
        for shard in list_shards(session, job.id, states=(ShardState.RUNNING,)):
            release_shard(session, shard.id, reason=reason, max_attempts=max_attempts)
        transition(job, JobState.CRASHED, reason=reason)
    session.flush()
    return jobs
