"""Jobs in the store: idempotent submission (also under concurrency), listing, shards."""

from __future__ import annotations

import threading
from datetime import timedelta
from typing import Any

import pytest
from physeme.jobs import JobState, plan_shards, transition
from physeme.store import (
    IdempotencyConflictError,
    Job,
    JobFilter,
    NotFoundError,
    StoreError,
    TakeSpec,
    count_jobs,
    create_job,
    create_shards,
    get_job,
    get_job_by_key,
    list_jobs,
    list_shards,
    register_capture,
)
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.exc import StaleDataError


def _submit(
    session: Session, seeded: Any, key: str, **overrides: Any
) -> tuple[Job, bool]:
    arguments: dict[str, Any] = {
        "idempotency_key": key,
        "kind": "inverse",
        "model_id": seeded.model_id,
        "take_ids": seeded.take_ids,
        "capture_id": seeded.capture_id,
        "options": {"lm_max_iterations": 50},
    }
    arguments.update(overrides)
    return create_job(session, **arguments)


def _job_count(sessions: sessionmaker[Session]) -> int:
    with sessions() as session:
        return int(session.scalar(select(func.count()).select_from(Job)) or 0)


def test_a_new_job_is_pending_with_its_references(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        job, created = _submit(session, seeded, "key-1")
        assert created
    with sessions() as session:
        job = get_job(session, job.id)
        assert job.state is JobState.PENDING
        assert [t.id for t in job.takes] == seeded.take_ids
        assert job.model_id == seeded.model_id
        assert job.options == {"lm_max_iterations": 50}
        assert job.created_at.tzinfo is not None
        assert job.started_at is None and job.finished_at is None


def test_the_same_key_twice_gives_one_job(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        first, created_first = _submit(session, seeded, "key-1")
    with sessions.begin() as session:
        second, created_second = _submit(session, seeded, "key-1")
    assert (created_first, created_second) == (True, False)
    assert first.id == second.id
    assert _job_count(sessions) == 1


def test_the_same_key_in_one_transaction_gives_one_job(
    session: Session, seeded: Any
) -> None:
    first, _ = _submit(session, seeded, "key-1")
    second, created = _submit(session, seeded, "key-1")
    assert second is first and not created


def test_a_key_reused_for_another_submission_is_a_conflict(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        _submit(session, seeded, "key-1")
    with sessions() as session, pytest.raises(IdempotencyConflictError, match="key-1"):
        _submit(session, seeded, "key-1", options={"lm_max_iterations": 99})


def test_concurrent_submissions_with_one_key_make_one_job(
    engine: Engine, sessions: sessionmaker[Session], seeded: Any
) -> None:
    threads = 6
    barrier = threading.Barrier(threads)
    ids: list[int] = []
    created: list[bool] = []
    errors: list[BaseException] = []

    def submit() -> None:
        try:
            with sessions() as session:
                barrier.wait(timeout=10)
                job, was_created = _submit(session, seeded, "same-key")
                # Hold the transaction open a moment so the others really overlap.
                session.execute(select(func.count()).select_from(Job))
                session.commit()
                ids.append(job.id)
                created.append(was_created)
        except Exception as error:  # noqa: BLE001 (re-raised in the test thread)
            errors.append(error)

    workers = [threading.Thread(target=submit) for _ in range(threads)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=30)
    assert not errors, errors
    assert len(set(ids)) == 1 and len(ids) == threads
    assert created.count(True) == 1
    assert _job_count(sessions) == 1


def test_unknown_references_are_not_found(session: Session, seeded: Any) -> None:
    with pytest.raises(NotFoundError, match="model 999"):
        _submit(session, seeded, "k1", model_id=999)
    with pytest.raises(NotFoundError, match="take"):
        _submit(session, seeded, "k2", take_ids=[seeded.take_ids[0], 999])
    with pytest.raises(NotFoundError, match="capture 999"):
        _submit(session, seeded, "k3", capture_id=999)


def test_takes_must_belong_to_the_capture(session: Session, seeded: Any) -> None:
    other, _ = register_capture(
        session,
        name="other",
        content_hash="c" * 64,
        path="/c2",
        takes=[
            TakeSpec(
                name="t",
                content_hash="d" * 64,
                path="/c2/t",
                frame_count=5,
                rate_hz=120.0,
                marker_count=10,
            )
        ],
    )
    with pytest.raises(StoreError, match="not part of capture"):
        _submit(session, seeded, "k", take_ids=[other.takes[0].id])


@pytest.mark.parametrize("key", ["", "x" * 201])
def test_bad_keys_are_refused(session: Session, seeded: Any, key: str) -> None:
    with pytest.raises(ValueError, match="idempotency key"):
        _submit(session, seeded, key)


def test_list_jobs_pages_newest_first_and_filters(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        jobs = [_submit(session, seeded, f"key-{i}")[0] for i in range(7)]
        transition(jobs[2], JobState.RUNNING)
        transition(jobs[5], JobState.CANCELLED, reason="user")
        jobs[6].kind = "rebuild"
    with sessions() as session:
        seen: list[int] = []
        cursor = None
        while True:
            page = list_jobs(session, limit=3, cursor=cursor)
            seen += [j.id for j in page.items]
            if page.next_cursor is None:
                break
            cursor = page.next_cursor
        assert seen == sorted((j.id for j in jobs), reverse=True)

        running = list_jobs(session, JobFilter(states=[JobState.RUNNING]))
        assert [j.id for j in running.items] == [jobs[2].id]
        not_done = JobFilter(
            states=[JobState.PENDING, JobState.RUNNING], kind="inverse"
        )
        assert count_jobs(session, not_done) == 5
        assert count_jobs(session, JobFilter(kind="rebuild")) == 1
        assert count_jobs(session, JobFilter(model_id=seeded.model_id + 1)) == 0
        first = jobs[0].created_at
        assert count_jobs(session, JobFilter(created_after=first)) == 7
        assert count_jobs(session, JobFilter(created_before=first)) == 0
        assert (
            count_jobs(session, JobFilter(created_before=first + timedelta(days=1)))
            == 7
        )
        assert get_job_by_key(session, "key-3") is not None
        assert get_job_by_key(session, "nope") is None
        with pytest.raises(NotFoundError):
            get_job(session, 12345)
        with pytest.raises(ValueError):
            list_jobs(session, limit=0)


def test_create_shards_stores_the_plan_and_the_total(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    plan = plan_shards(seeded.frames, shard_count=5, burn_in_frames=3)
    with sessions.begin() as session:
        job, _ = _submit(session, seeded, "k")
        create_shards(session, job, plan)
    with sessions() as session:
        job = get_job(session, job.id)
        assert job.frames_total == sum(seeded.frames.values())
        shards = list_shards(session, job.id)
        assert [(s.take_id, s.solve_start, s.commit_start, s.end) for s in shards] == [
            (p.take, p.solve_start, p.commit_start, p.end) for p in plan
        ]
        with pytest.raises(StoreError, match="already has shards"):
            create_shards(session, job, plan)


def test_create_shards_refuses_foreign_takes_and_overlong_ranges(
    session: Session, seeded: Any
) -> None:
    job, _ = _submit(session, seeded, "k", take_ids=seeded.take_ids[:1])
    other_take = seeded.take_ids[1]
    with pytest.raises(StoreError, match="not part of job"):
        create_shards(session, job, plan_shards({other_take: 10}, shard_count=1))
    first = seeded.take_ids[0]
    with pytest.raises(StoreError, match="frames"):
        create_shards(session, job, plan_shards({first: 1000}, shard_count=1))


def test_a_write_based_on_a_stale_read_fails(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        job, _ = _submit(session, seeded, "k")
        transition(job, JobState.RUNNING)
    with sessions() as loop:
        finished = get_job(loop, job.id)
        loop.commit()  # the job loop read the job, then went on working
        with sessions.begin() as api:
            transition(get_job(api, job.id), JobState.CANCELLED, reason="user asked")
        transition(finished, JobState.COMPLETED)  # valid for what the loop saw: running
        with pytest.raises(StaleDataError):
            loop.commit()
    with sessions() as session:
        assert get_job(session, job.id).state is JobState.CANCELLED


def test_a_submission_racing_an_uncommitted_one_returns_the_winner(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    # The loser's look-up finds nothing (the winner has not committed), so its insert
    # meets the unique constraint: on PostgreSQL it waits for the winner, fails, rolls
    # back its savepoint and returns the winner's job; on SQLite it waits at BEGIN.
    result: dict[str, Any] = {}

    def loser() -> None:
        try:
            with sessions() as session:
                job, created = _submit(session, seeded, "raced")
                session.commit()
                result["job"] = (job.id, created)
        except Exception as error:  # noqa: BLE001 (re-raised below)
            result["error"] = error

    with sessions() as winner:
        job, created = _submit(winner, seeded, "raced")
        assert created
        thread = threading.Thread(target=loser)
        thread.start()
        thread.join(timeout=0.5)
        assert thread.is_alive(), "the loser should be waiting for the winner"
        winner.commit()
        thread.join(timeout=10)
    assert "error" not in result, result.get("error")
    assert result["job"] == (job.id, False)
    assert _job_count(sessions) == 1
