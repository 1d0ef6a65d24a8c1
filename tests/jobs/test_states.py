"""Job and shard state machines: allowed edges, terminal states refuse, side effects."""

from __future__ import annotations

import itertools

import pytest
from physeme.errors import PhysemeError
from physeme.jobs import (
    JOB_TRANSITIONS,
    SHARD_TRANSITIONS,
    InvalidTransitionError,
    JobState,
    ShardState,
    TerminalStateError,
    transition,
    transition_shard,
)
from physeme.store import Job, Shard


def _job(state: JobState) -> Job:
    return Job(
        id=1,
        kind="inverse",
        state=state,
        idempotency_key="k",
        request_hash="h",
        model_id=1,
        options={},
        frames_total=0,
    )


def _shard(state: ShardState) -> Shard:
    return Shard(
        id=1,
        job_id=1,
        position=0,
        take_id=1,
        solve_start=0,
        commit_start=0,
        end=10,
        state=state,
        attempts=0,
    )


def test_terminal_states() -> None:
    assert {s for s in JobState if s.is_terminal()} == {
        JobState.COMPLETED,
        JobState.FAILED,
        JobState.CANCELLED,
    }
    assert {s for s in ShardState if s.is_terminal()} == {
        ShardState.COMPLETED,
        ShardState.FAILED,
        ShardState.CANCELLED,
    }
    # Crashed is resumable, so it is not terminal.
    assert not JobState.CRASHED.is_terminal()


def test_the_documented_job_edges() -> None:
    assert JOB_TRANSITIONS[JobState.PENDING] == {
        JobState.RUNNING,
        JobState.CANCELLED,
        JobState.FAILED,
    }
    assert JOB_TRANSITIONS[JobState.RUNNING] == {
        JobState.COMPLETED,
        JobState.FAILED,
        JobState.CANCELLED,
        JobState.CRASHED,
    }
    assert JOB_TRANSITIONS[JobState.CRASHED] == {
        JobState.RUNNING,
        JobState.CANCELLED,
        JobState.FAILED,
    }
    for state in JobState:
        assert (not JOB_TRANSITIONS[state]) == state.is_terminal()
    for shard_state in ShardState:
        assert (not SHARD_TRANSITIONS[shard_state]) == shard_state.is_terminal()


@pytest.mark.parametrize(
    ("current", "new"), list(itertools.product(JobState, JobState))
)
def test_every_job_edge_is_allowed_or_refused(current: JobState, new: JobState) -> None:
    job = _job(current)
    if new in JOB_TRANSITIONS[current]:
        transition(job, new, reason="because")
        assert job.state is new
        return
    expected = TerminalStateError if current.is_terminal() else InvalidTransitionError
    with pytest.raises(expected) as caught:
        transition(job, new)
    assert isinstance(caught.value, PhysemeError)
    assert str(current) in str(caught.value) and str(new) in str(caught.value)
    assert job.state is current


@pytest.mark.parametrize(
    ("current", "new"), list(itertools.product(ShardState, ShardState))
)
def test_every_shard_edge_is_allowed_or_refused(
    current: ShardState, new: ShardState
) -> None:
    shard = _shard(current)
    if new in SHARD_TRANSITIONS[current]:
        transition_shard(shard, new)
        assert shard.state is new
        return
    expected = TerminalStateError if current.is_terminal() else InvalidTransitionError
    with pytest.raises(expected):
        transition_shard(shard, new)
    assert shard.state is current


def test_job_timestamps_and_error_follow_the_state() -> None:
    job = _job(JobState.PENDING)
    transition(job, JobState.RUNNING)
    started = job.started_at
    assert started is not None and job.finished_at is None and job.error is None
    transition(job, JobState.CRASHED, reason="orchestrator restarted")
    assert job.error == "orchestrator restarted" and job.finished_at is None
    transition(job, JobState.RUNNING)  # resume
    assert job.started_at == started, "a resume keeps the first start time"
    assert job.error is None
    transition(job, JobState.FAILED, reason="12 shards failed")
    assert job.finished_at is not None and job.error == "12 shards failed"
    with pytest.raises(TerminalStateError, match="failed"):
        transition(job, JobState.RUNNING)


def test_each_claim_of_a_shard_counts_an_attempt() -> None:
    shard = _shard(ShardState.PENDING)
    transition_shard(shard, ShardState.RUNNING)
    assert shard.attempts == 1 and shard.claimed_at is not None
    transition_shard(shard, ShardState.PENDING, reason="worker lost")
    transition_shard(shard, ShardState.RUNNING)
    assert shard.attempts == 2 and shard.error == "worker lost"
    transition_shard(shard, ShardState.COMPLETED)
    assert shard.finished_at is not None
