"""Shards in the store: claim, heartbeat, commit results, complete, release, retry.

A shard is *held* by one worker while it is ``running``: the holder heartbeats, commits
frames and completes it; any of these from a worker that no longer holds it (its lease
was released after a missed heartbeat, and maybe claimed by another) raises
:class:`~physeme.store.errors.ShardLeaseError`, so a zombie worker cannot write over its
successor's state. Results themselves are upserts, so even a zombie's frames are
harmless duplicates of the same solve.

Every state change goes through :func:`physeme.jobs.transition_shard`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from datetime import datetime, timedelta

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from physeme.jobs.states import ShardState, transition_shard, utc_now
from physeme.store.errors import NotFoundError, ShardLeaseError, StoreError
from physeme.store.models import FrameResult, Shard
from physeme.store.results import FrameRow, upsert_frame_results


def get_shard(session: Session, shard_id: int, *, for_update: bool = False) -> Shard:
    """The shard with this id, read afresh from the database, or NotFoundError.

    Args:
        for_update: Lock the row until the transaction ends (PostgreSQL ``FOR UPDATE``;
            SQLite transactions already hold the database's write lock).
    """
    shard = session.get(
        Shard, shard_id, populate_existing=True, with_for_update=True if for_update else None
    )
    if shard is None:
        raise NotFoundError(f"shard {shard_id} not found")
    return shard


def list_shards(session: Session, job_id: int, *, states: Sequence[ShardState] = ()) -> list[Shard]:
    """A job's shards in plan order, optionally only those in ``states``."""
    statement = select(Shard).where(Shard.job_id == job_id)
    if states:
        statement = statement.where(Shard.state.in_(list(states)))
    return list(session.scalars(statement.order_by(Shard.position)))


def shard_state_counts(session: Session, job_id: int) -> dict[ShardState, int]:
    """How many of a job's shards are in each state (every state present, maybe 0)."""
    counts = dict.fromkeys(ShardState, 0)
    rows = session.execute(
        select(Shard.state, func.count()).where(Shard.job_id == job_id).group_by(Shard.state)
    )
    for state, count in rows:
        counts[ShardState(state)] = int(count)
    return counts


def claim_shard(session: Session, job_id: int, worker_id: str) -> Shard | None:
    """Gives ``worker_id`` the first pending shard of a job, or None if there is none.

    On PostgreSQL the candidate row is locked with ``FOR UPDATE SKIP LOCKED``, so
    concurrent claimers take different shards without waiting; on SQLite the
    transaction's write lock serialises them. The shard's version counter backs both:
    a claim that races anyway fails at flush with ``StaleDataError``.

    Returns:
        The shard, now ``running`` and held by ``worker_id``; work starts at
        ``shard.resume_frame`` (after its last committed frame, for a retry).
    """
    statement = (
        select(Shard)
        .where(Shard.job_id == job_id, Shard.state == ShardState.PENDING)
        .order_by(Shard.position)
        .limit(1)
        .with_for_update(skip_locked=True)
    )
    shard = session.scalars(statement).first()
    if shard is None:
        return None
    transition_shard(shard, ShardState.RUNNING)
    shard.worker_id = worker_id
    session.flush()
    return shard


def _held(session: Session, shard_id: int, worker_id: str) -> Shard:
    # Read afresh and lock: the lease check must see the latest holder, not a cached one.
    shard = get_shard(session, shard_id, for_update=True)
    if shard.state is not ShardState.RUNNING or shard.worker_id != worker_id:
        raise ShardLeaseError(
            f"worker {worker_id!r} does not hold shard {shard_id} (it is {shard.state}, "
            f"last held by {shard.worker_id!r})"
        )
    return shard


def heartbeat_shard(
    session: Session, shard_id: int, worker_id: str, *, now: datetime | None = None
) -> Shard:
    """Records that ``worker_id`` is still working on the shard.

    Raises:
        ShardLeaseError: The worker no longer holds the shard: it should stop.
    """
    shard = _held(session, shard_id, worker_id)
    shard.heartbeat_at = now if now is not None else utc_now()
    session.flush()
    return shard


def commit_shard_frames(
    session: Session,
    shard_id: int,
    worker_id: str,
    rows: Sequence[FrameRow],
    *,
    now: datetime | None = None,
) -> Shard:
    """Upserts frames a held shard solved and advances its last committed frame.

    Counts as a heartbeat. Burn-in frames (before ``commit_start``) must not be passed.

    Raises:
        ShardLeaseError: The worker no longer holds the shard.
        ValueError: A row belongs to another job or take, or lies outside the shard's
            commit range ``[commit_start, end)``.
    """
    shard = _held(session, shard_id, worker_id)
    for row in rows:
        if row.job_id != shard.job_id or row.take_id != shard.take_id:
            raise ValueError(
                f"frame {row.frame} of job {row.job_id}, take {row.take_id} is not for shard "
                f"{shard.id} (job {shard.job_id}, take {shard.take_id})"
            )
        if not shard.commit_start <= row.frame < shard.end:
            raise ValueError(
                f"frame {row.frame} is outside shard {shard.id}'s commit range "
                f"[{shard.commit_start}, {shard.end})"
            )
    now = now if now is not None else utc_now()
    stamped = [replace(row, shard_id=shard.id) for row in rows]
    upsert_frame_results(session, stamped, now=now)
    if rows:
        highest = max(row.frame for row in rows)
        if shard.last_committed_frame is None or highest > shard.last_committed_frame:
            shard.last_committed_frame = highest
    shard.heartbeat_at = now
    session.flush()
    return shard


def last_committed_frame(session: Session, shard: Shard) -> int | None:
    """The highest frame of the shard's commit range that has a stored result.

    Read from the results themselves, so it is right even for frames written by
    :func:`~physeme.store.upsert_frame_results` directly; ``shard.last_committed_frame``
    is the same number kept by :func:`commit_shard_frames` for cheap listing.
    """
    value = session.scalar(
        select(func.max(FrameResult.frame)).where(
            FrameResult.job_id == shard.job_id,
            FrameResult.take_id == shard.take_id,
            FrameResult.frame >= shard.commit_start,
            FrameResult.frame < shard.end,
        )
    )
    return None if value is None else int(value)


def complete_shard(session: Session, shard_id: int, worker_id: str) -> Shard:
    """Marks a held shard completed once every frame of its commit range is stored.

    Raises:
        ShardLeaseError: The worker no longer holds the shard.
        StoreError: Frames of the commit range are missing.
    """
    shard = _held(session, shard_id, worker_id)
    stored = session.scalar(
        select(func.count())
        .select_from(FrameResult)
        .where(
            FrameResult.job_id == shard.job_id,
            FrameResult.take_id == shard.take_id,
            FrameResult.frame >= shard.commit_start,
            FrameResult.frame < shard.end,
        )
    )
    expected = shard.end - shard.commit_start
    if stored != expected:
        raise StoreError(
            f"shard {shard.id} cannot complete: {stored} of its {expected} frames "
            f"[{shard.commit_start}, {shard.end}) are stored"
        )
    transition_shard(shard, ShardState.COMPLETED)
    session.flush()
    return shard


def release_shard(
    session: Session,
    shard_id: int,
    *,
    reason: str,
    max_attempts: int,
    worker_id: str | None = None,
) -> Shard:
    """Ends a running shard's attempt: back to pending for a retry, or failed.

    Args:
        reason: Why the attempt ended (kept in ``shard.error``).
        max_attempts: Attempts a shard gets; once it has had them, it fails.
        worker_id: If given, only release the shard if this worker holds it.

    Returns:
        The shard, ``pending`` (to be claimed again, resuming after its last committed
        frame) or ``failed``.

    Raises:
        ShardLeaseError: ``worker_id`` given and it does not hold the shard.
        TerminalStateError / InvalidTransitionError: The shard is not running.
    """
    if max_attempts < 1:
        raise ValueError(f"max_attempts must be at least 1, got {max_attempts}")
    shard = _held(session, shard_id, worker_id) if worker_id else get_shard(session, shard_id)
    exhausted = shard.attempts >= max_attempts
    transition_shard(
        shard,
        ShardState.FAILED if exhausted else ShardState.PENDING,
        reason=f"{reason} (attempt {shard.attempts} of {max_attempts})",
    )
    session.flush()
    return shard


def release_stale_shards(
    session: Session,
    *,
    heartbeat_timeout: timedelta,
    max_attempts: int,
    job_id: int | None = None,
    now: datetime | None = None,
) -> list[Shard]:
    """Releases running shards whose holder has not heartbeat within the timeout.

    Returns:
        The shards released (now pending or failed), in id order.
    """
    now = now if now is not None else utc_now()
    statement = select(Shard).where(
        Shard.state == ShardState.RUNNING, Shard.heartbeat_at < now - heartbeat_timeout
    )
    if job_id is not None:
        statement = statement.where(Shard.job_id == job_id)
    stale = list(session.scalars(statement.order_by(Shard.id).with_for_update(skip_locked=True)))
    for shard in stale:
        silent = (now - shard.heartbeat_at).total_seconds() if shard.heartbeat_at else 0.0
        release_shard(
            session,
            shard.id,
            reason=f"worker {shard.worker_id!r} silent for {silent:.0f} s",
            max_attempts=max_attempts,
        )
    return stale


def cancel_shards(session: Session, job_id: int, *, reason: str = "job cancelled") -> int:
    """Cancels every shard of a job that is not finished yet; returns how many."""
    # Locked (in id order) and re-read: a worker may be committing a frame of one of
    # them right now; its transaction finishes first and the version read is current.
    statement = (
        select(Shard)
        .where(Shard.job_id == job_id)
        .where(Shard.state.in_([ShardState.PENDING, ShardState.RUNNING]))
        .order_by(Shard.id)
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    open_shards = list(session.scalars(statement))
    for shard in open_shards:
        transition_shard(shard, ShardState.CANCELLED, reason=reason)
    session.flush()
    return len(open_shards)
