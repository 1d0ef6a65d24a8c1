"""Shards in the store: claims, leases, commits, retries that resume, stale heartbeats."""

from __future__ import annotations

import threading
from dataclasses import replace
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
from physeme.jobs import (
    FrameStatus,
    InvalidTransitionError,
    JobState,
    ShardState,
    TerminalStateError,
    plan_shards,
    transition,
    utc_now,
)
from physeme.store import (
    FrameRow,
    ShardLeaseError,
    StoreError,
    cancel_shards,
    claim_shard,
    commit_shard_frames,
    complete_shard,
    create_job,
    create_shards,
    get_job,
    get_shard,
    heartbeat_shard,
    last_committed_frame,
    list_shards,
    mark_interrupted_jobs,
    release_shard,
    release_stale_shards,
    shard_state_counts,
    upsert_frame_results,
)
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker


def _planned_job(
    sessions: sessionmaker[Session], seeded: Any, *, shards: int = 4, burn_in: int = 2
) -> int:
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="k",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
        )
        create_shards(
            session,
            job,
            plan_shards(seeded.frames, shard_count=shards, burn_in_frames=burn_in),
        )
        return job.id


def _rows(shard: Any, frames: range) -> list[FrameRow]:
    return [
        FrameRow(
            job_id=shard.job_id,
            take_id=shard.take_id,
            frame=f,
            status=FrameStatus.CONVERGED,
            activations=np.zeros(4),
            jaw=np.zeros(3),
            head_pose=None,
            marker_rms_mm=1.0,
            marker_max_mm=2.0,
            lm_iterations=3,
            newton_iterations=9,
            seconds=0.1,
        )
        for f in frames
    ]


def test_claims_hand_out_pending_shards_in_plan_order(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=3)
    claimed: list[tuple[int, str | None, int, ShardState]] = []
    with sessions.begin() as session:
        while (
            shard := claim_shard(session, job_id, f"worker-{len(claimed)}")
        ) is not None:
            claimed.append(
                (shard.position, shard.worker_id, shard.attempts, shard.state)
            )
    assert claimed == [(i, f"worker-{i}", 1, ShardState.RUNNING) for i in range(3)]
    with sessions() as session:
        counts = shard_state_counts(session, job_id)
        assert counts[ShardState.RUNNING] == 3 and counts[ShardState.PENDING] == 0
        assert all(s.heartbeat_at is not None for s in list_shards(session, job_id))


def test_a_shard_commits_its_frames_and_completes(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded)
    with sessions.begin() as session:
        shard = claim_shard(session, job_id, "w")
        assert shard is not None
        with pytest.raises(StoreError, match="0 of"):
            complete_shard(session, shard.id, "w")
        commit_shard_frames(
            session, shard.id, "w", _rows(shard, range(shard.commit_start, 5))
        )
        assert shard.last_committed_frame == 4 and shard.resume_frame == 5
        commit_shard_frames(session, shard.id, "w", _rows(shard, range(5, shard.end)))
        assert last_committed_frame(session, shard) == shard.end - 1
        complete_shard(session, shard.id, "w")
        assert shard.state is ShardState.COMPLETED and shard.finished_at is not None


def test_frames_outside_the_commit_range_are_refused(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=3, burn_in=3)
    with sessions.begin() as session:
        claim_shard(session, job_id, "a")
        claim_shard(session, job_id, "b")
    with sessions() as session:
        shards = list_shards(session, job_id)
        # Two shards of the 40-frame take: the second has burn-in frames before its start.
        split = shards[1]
        assert (
            split.take_id == shards[0].take_id
            and split.solve_start < split.commit_start
        )
        burn_in = _rows(split, range(split.solve_start, split.commit_start))
        with pytest.raises(ValueError, match="outside"):
            commit_shard_frames(session, split.id, "b", burn_in)
        with pytest.raises(ValueError, match="outside"):
            commit_shard_frames(
                session, split.id, "b", _rows(split, range(split.end, split.end + 1))
            )
        other_take = replace(
            _rows(split, range(split.commit_start, split.commit_start + 1))[0],
            take_id=seeded.take_ids[1],
        )
        with pytest.raises(ValueError, match="not for shard"):
            commit_shard_frames(session, split.id, "b", [other_take])


def test_only_the_holder_may_heartbeat_commit_or_complete(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded)
    with sessions.begin() as session:
        shard = claim_shard(session, job_id, "holder")
        assert shard is not None
        heartbeat_shard(session, shard.id, "holder")
        with pytest.raises(ShardLeaseError, match="intruder"):
            heartbeat_shard(session, shard.id, "intruder")
        with pytest.raises(ShardLeaseError):
            commit_shard_frames(session, shard.id, "intruder", [])
        with pytest.raises(ShardLeaseError):
            complete_shard(session, shard.id, "intruder")
        release_shard(session, shard.id, reason="worker lost", max_attempts=3)
        with pytest.raises(ShardLeaseError):
            heartbeat_shard(session, shard.id, "holder")


def test_a_released_shard_resumes_after_its_last_committed_frame(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded)
    with sessions.begin() as session:
        shard = claim_shard(session, job_id, "first")
        assert shard is not None
        commit_shard_frames(session, shard.id, "first", _rows(shard, range(6)))
        release_shard(
            session, shard.id, reason="worker died", max_attempts=3, worker_id="first"
        )
        assert shard.state is ShardState.PENDING and "worker died" in (
            shard.error or ""
        )
    with sessions.begin() as session:
        again = claim_shard(session, job_id, "second")
        assert again is not None and again.id == shard.id
        assert again.attempts == 2 and again.resume_frame == 6
        # The retry writes idempotently, even over frames the first attempt committed.
        commit_shard_frames(
            session, again.id, "second", _rows(again, range(4, again.end))
        )
        complete_shard(session, again.id, "second")


def test_a_shard_fails_once_its_attempts_are_used_up(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=2)
    with sessions.begin() as session:
        for attempt in range(1, 3):
            claimed = claim_shard(session, job_id, f"w{attempt}")
            assert claimed is not None and claimed.position == 0
            shard = release_shard(
                session, claimed.id, reason="solver crashed", max_attempts=2
            )
        assert shard.state is ShardState.FAILED
        assert "attempt 2 of 2" in (shard.error or "")
        with pytest.raises(TerminalStateError):
            release_shard(session, shard.id, reason="again", max_attempts=5)
        pending = get_shard(session, shard.id + 1)
        with pytest.raises(InvalidTransitionError):
            release_shard(session, pending.id, reason="not running", max_attempts=5)


def test_stale_shards_are_released(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=3)
    now = utc_now()
    with sessions.begin() as session:
        quiet = claim_shard(session, job_id, "quiet")
        alive = claim_shard(session, job_id, "alive")
        assert quiet is not None and alive is not None
        quiet.heartbeat_at = now - timedelta(minutes=5)
        heartbeat_shard(session, alive.id, "alive", now=now - timedelta(seconds=10))
    with sessions.begin() as session:
        released = release_stale_shards(
            session,
            heartbeat_timeout=timedelta(minutes=1),
            max_attempts=3,
            job_id=job_id,
            now=now,
        )
        assert [s.id for s in released] == [quiet.id]
        assert released[0].state is ShardState.PENDING
        assert "silent for 300 s" in (released[0].error or "")
    with sessions() as session:
        assert get_shard(session, alive.id).state is ShardState.RUNNING


def test_cancel_shards_stops_only_unfinished_ones(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=3)
    with sessions.begin() as session:
        done = claim_shard(session, job_id, "w")
        assert done is not None
        upsert_frame_results(session, _rows(done, range(done.commit_start, done.end)))
        complete_shard(session, done.id, "w")
        claim_shard(session, job_id, "w2")
        assert cancel_shards(session, job_id) == 2
        counts = shard_state_counts(session, job_id)
        assert counts[ShardState.COMPLETED] == 1 and counts[ShardState.CANCELLED] == 2


def test_concurrent_claimers_never_share_a_shard(
    engine: Engine, sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=12, burn_in=0)
    claims: list[tuple[str, int]] = []
    errors: list[BaseException] = []
    barrier = threading.Barrier(4)

    def claimer(name: str) -> None:
        try:
            barrier.wait(timeout=10)
            while True:
                with sessions.begin() as session:
                    shard = claim_shard(session, job_id, name)
                    if shard is None:
                        return
                    claims.append((name, shard.id))
        except Exception as error:  # noqa: BLE001 (re-raised in the test thread)
            errors.append(error)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert not errors, errors
    ids = [shard_id for _, shard_id in claims]
    assert len(ids) == 12 and len(set(ids)) == 12
    with sessions() as session:
        for shard in list_shards(session, job_id):
            assert shard.attempts == 1
            assert (shard.worker_id, shard.id) in claims


def test_jobs_interrupted_by_a_restart_crash_and_resume_where_they_stopped(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    job_id = _planned_job(sessions, seeded, shards=3)
    with sessions.begin() as session:
        job = get_job(session, job_id)
        transition(job, JobState.RUNNING)
        shard = claim_shard(session, job_id, "w")
        assert shard is not None
        commit_shard_frames(
            session, shard.id, "w", _rows(shard, range(shard.commit_start, 7))
        )
    with sessions.begin() as session:
        crashed = mark_interrupted_jobs(
            session, reason="orchestrator restarted", max_attempts=3
        )
        assert [j.id for j in crashed] == [job_id]
        assert crashed[0].state is JobState.CRASHED
        assert crashed[0].error == "orchestrator restarted"
        assert mark_interrupted_jobs(session, reason="again", max_attempts=3) == []
    with sessions.begin() as session:
        job = get_job(session, job_id, for_update=True)
        transition(job, JobState.RUNNING)  # resume
        again = claim_shard(session, job_id, "w2")
        assert again is not None and again.id == shard.id
        assert again.resume_frame == 7 and again.attempts == 2
