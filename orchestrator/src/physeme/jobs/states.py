"""The job and shard state machines, and the one place a state changes.

Job states (state → where it may go)::

    pending  → running, cancelled, failed    (failed: planning or validation failed)
    running  → completed, failed, cancelled, crashed
    crashed  → running (resume), cancelled, failed
    completed, failed, cancelled: terminal

``completed``, ``failed`` and ``cancelled`` are terminal: nothing leaves them. ``crashed``
is *not* terminal: it marks a job whose orchestrator or cluster went away while it ran
(found at start-up, or when every shard lost its heartbeat); resuming it goes back to
``running`` and the shards pick up after their last committed frame.

Shard states::

    pending  → running (claimed by a worker), cancelled
    running  → completed, failed (attempts used up), cancelled,
               pending (released for a retry: worker lost, error with attempts left,
               heartbeat expired; the retry resumes after the last committed frame)
    completed, failed, cancelled: terminal

``completed``, ``failed`` and ``cancelled`` are terminal for a shard too.

Every state change goes through :func:`transition` (jobs) or :func:`transition_shard`
(shards): they check the edge, refuse to leave a terminal state with a
:class:`~physeme.jobs.errors.TerminalStateError`, and keep the timestamps, attempt counter
and error message consistent with the state. Neither touches the database session: the
caller flushes and commits. A change to the current state is not an edge (it raises), so
callers that want an idempotent "cancel" check ``job.state`` first.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import TYPE_CHECKING, TypeVar

from physeme.jobs.errors import InvalidTransitionError, TerminalStateError

if TYPE_CHECKING:
    from physeme.store.models import Job, Shard


def utc_now() -> datetime:
    """The current time, timezone-aware, in UTC (the store keeps every timestamp in UTC)."""
    return datetime.now(UTC)


class JobState(enum.StrEnum):
    """Where a job is in its life; see the module docstring for the edges."""

    PENDING = "pending"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"
    CRASHED = "crashed"

    def is_terminal(self) -> bool:
        """True for states nothing leaves: completed, failed, cancelled."""
        return self in _JOB_TERMINAL


class ShardState(enum.StrEnum):
    """Where a shard is in its life; see the module docstring for the edges."""

    PENDING = "pending"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"

    def is_terminal(self) -> bool:
        """True for states nothing leaves: completed, failed, cancelled."""
        return self in _SHARD_TERMINAL


class FrameStatus(enum.StrEnum):
    """The outcome of one frame's inverse solve, as committed to the store.

    ``converged`` and ``not_converged`` (the solver stopped at its iteration limit) both
    carry a usable result; ``failed`` frames (the equilibrium or the inverse solve had no
    answer) are committed too, so a retry never redoes them, and counted as failed.
    """

    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"
    FAILED = "failed"


_JOB_TERMINAL = frozenset({JobState.COMPLETED, JobState.FAILED, JobState.CANCELLED})
_SHARD_TERMINAL = frozenset({ShardState.COMPLETED, ShardState.FAILED, ShardState.CANCELLED})

#: Allowed job edges: state → states it may go to.
JOB_TRANSITIONS: Mapping[JobState, frozenset[JobState]] = {
    JobState.PENDING: frozenset({JobState.RUNNING, JobState.CANCELLED, JobState.FAILED}),
    JobState.RUNNING: frozenset(
        {JobState.COMPLETED, JobState.FAILED, JobState.CANCELLED, JobState.CRASHED}
    ),
    JobState.CRASHED: frozenset({JobState.RUNNING, JobState.CANCELLED, JobState.FAILED}),
    JobState.COMPLETED: frozenset(),
    JobState.FAILED: frozenset(),
    JobState.CANCELLED: frozenset(),
}

#: Allowed shard edges: state → states it may go to.
SHARD_TRANSITIONS: Mapping[ShardState, frozenset[ShardState]] = {
    ShardState.PENDING: frozenset({ShardState.RUNNING, ShardState.CANCELLED}),
    ShardState.RUNNING: frozenset(
        {ShardState.PENDING, ShardState.COMPLETED, ShardState.FAILED, ShardState.CANCELLED}
    ),
    ShardState.COMPLETED: frozenset(),
    ShardState.FAILED: frozenset(),
    ShardState.CANCELLED: frozenset(),
}


_S = TypeVar("_S", JobState, ShardState)


def _check_edge(what: str, current: _S, new: _S, edges: Mapping[_S, frozenset[_S]]) -> None:
    allowed = edges[current]
    if new in allowed:
        return
    error = TerminalStateError if current.is_terminal() else InvalidTransitionError
    raise error(what, str(current), str(new), frozenset(str(s) for s in allowed))


def transition(job: Job, new_state: JobState, *, reason: str | None = None) -> None:
    """Moves a job to ``new_state``: the only way a job's state changes.

    Side effects, on the object only (the caller flushes and commits): ``started_at`` is
    set the first time the job runs; ``finished_at`` when it reaches a terminal state;
    ``error`` takes ``reason`` when one is given, and is cleared when the job (re)starts
    running without one; ``updated_at`` is bumped.

    Args:
        job: The job, attached to a session or not.
        new_state: Where it goes.
        reason: Why, in words for the user (kept in ``job.error``); expected for
            failed, cancelled and crashed.

    Raises:
        TerminalStateError: The job is completed, failed or cancelled.
        InvalidTransitionError: ``new_state`` is not reachable from the current state.
    """
    current = JobState(job.state)
    _check_edge(f"job {job.id}", current, new_state, JOB_TRANSITIONS)
    now = utc_now()
    job.state = new_state
    job.updated_at = now
    if new_state is JobState.RUNNING:
        if job.started_at is None:
            job.started_at = now
        job.error = reason
    elif reason is not None:
        job.error = reason
    if new_state.is_terminal():
        job.finished_at = now


def transition_shard(shard: Shard, new_state: ShardState, *, reason: str | None = None) -> None:
    """Moves a shard to ``new_state``: the only way a shard's state changes.

    Side effects, on the object only: entering ``running`` counts an attempt and stamps
    ``claimed_at`` and ``heartbeat_at``; a terminal state stamps ``finished_at``;
    ``error`` takes ``reason`` when one is given (kept across a release, so the next
    attempt can see why the last one ended). ``worker_id`` is the claimer's business
    (set by :func:`physeme.store.claim_shard`).

    Args:
        shard: The shard, attached to a session or not.
        new_state: Where it goes.
        reason: Why, in words (kept in ``shard.error``).

    Raises:
        TerminalStateError: The shard is completed, failed or cancelled.
        InvalidTransitionError: ``new_state`` is not reachable from the current state.
    """
    current = ShardState(shard.state)
    _check_edge(f"shard {shard.id}", current, new_state, SHARD_TRANSITIONS)
    now = utc_now()
    shard.state = new_state
    if new_state is ShardState.RUNNING:
        shard.attempts = (shard.attempts or 0) + 1
        shard.claimed_at = now
        shard.heartbeat_at = now
    if reason is not None:
        shard.error = reason
    if new_state.is_terminal():
        shard.finished_at = now
