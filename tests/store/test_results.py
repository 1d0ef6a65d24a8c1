"""Frame results: upserts never duplicate, progress statistics and ETA are right."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from physeme.jobs import FrameStatus, JobState, plan_shards, transition
from physeme.store import (
    FrameResult,
    FrameRow,
    create_job,
    create_shards,
    get_job,
    job_progress,
    list_frame_results,
    upsert_frame_results,
)
from physeme.store.results import UPSERT_BATCH
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

T0 = datetime(2026, 12, 12, 12, 0, tzinfo=UTC)


def _row(
    job_id: int,
    take_id: int,
    frame: int,
    *,
    rms: float | None = 1.0,
    status: FrameStatus = FrameStatus.CONVERGED,
    scale: float = 0.1,
) -> FrameRow:
    return FrameRow(
        job_id=job_id,
        take_id=take_id,
        frame=frame,
        status=status,
        activations=np.full(4, scale),
        jaw=[0.1, -0.2, 0.3 * scale],
        head_pose=np.eye(4),
        marker_rms_mm=rms,
        marker_max_mm=None if rms is None else 2 * rms,
        lm_iterations=7,
        newton_iterations=31,
        seconds=0.5,
    )


def _job(session: Session, seeded: Any, *, planned: bool = True) -> int:
    job, _ = create_job(
        session,
        idempotency_key="k",
        kind="inverse",
        model_id=seeded.model_id,
        take_ids=seeded.take_ids,
    )
    if planned:
        create_shards(session, job, plan_shards(seeded.frames, shard_count=2))
    return job.id


def test_upserting_a_frame_twice_keeps_one_row_with_the_latest_values(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    take = seeded.take_ids[0]
    with sessions.begin() as session:
        job_id = _job(session, seeded)
        upsert_frame_results(session, [_row(job_id, take, f) for f in range(3)], now=T0)
    with sessions.begin() as session:
        retry = [
            _row(job_id, take, 1, rms=0.25, scale=0.9, status=FrameStatus.NOT_CONVERGED)
        ]
        assert upsert_frame_results(session, retry, now=T0 + timedelta(seconds=5)) == 1
    with sessions() as session:
        rows = list_frame_results(session, job_id, take_id=take)
        assert [r.frame for r in rows] == [0, 1, 2]
        updated = rows[1]
        assert updated.marker_rms_mm == 0.25 and updated.marker_max_mm == 0.5
        assert updated.status is FrameStatus.NOT_CONVERGED
        assert updated.committed_at == T0 + timedelta(seconds=5)
        np.testing.assert_array_equal(
            updated.activations_array(), np.full(4, 0.9, np.float32)
        )
        assert updated.activations_array().dtype == np.float32
        np.testing.assert_allclose(updated.jaw_array(), [0.1, -0.2, 0.27])
        pose = updated.head_pose_array()
        assert pose is not None
        np.testing.assert_array_equal(pose, np.eye(4))
        assert rows[0].marker_rms_mm == 1.0


def test_large_batches_and_repeats_never_duplicate(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    take = seeded.take_ids[0]
    frames = UPSERT_BATCH + 37
    with sessions.begin() as session:
        job_id = _job(session, seeded, planned=False)
        rows = [_row(job_id, take, f) for f in range(frames)]
        assert upsert_frame_results(session, rows) == frames
        assert upsert_frame_results(session, rows[::2]) == len(rows[::2])
        assert upsert_frame_results(session, []) == 0
    with sessions() as session:
        count = session.scalar(select(func.count()).select_from(FrameResult))
        assert count == frames


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"jaw": [1.0, 2.0]}, "jaw"),
        ({"head_pose": np.eye(3)}, "head_pose"),
        ({"activations": [[0.1, 0.2]]}, "activations"),
        ({"activations": [0.1, float("nan")]}, "finite"),
        ({"marker_rms_mm": -1.0}, "marker_rms_mm"),
        ({"frame": -1}, "negative"),
    ],
)
def test_bad_rows_are_refused(
    session: Session, seeded: Any, change: dict[str, Any], message: str
) -> None:
    job_id = _job(session, seeded, planned=False)
    good = _row(job_id, seeded.take_ids[0], 0)
    bad = FrameRow(**{**good.__dict__, **change})
    with pytest.raises(ValueError, match=message):
        upsert_frame_results(session, [bad])


def test_progress_counts_and_residual_statistics_on_known_data(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    take_a, take_b = seeded.take_ids
    residuals = [0.5, 3.0, 1.0, 2.0, 10.0, 0.25, 4.0]
    with sessions.begin() as session:
        job_id = _job(session, seeded)
        rows = [_row(job_id, take_a, f, rms=r) for f, r in enumerate(residuals)]
        rows.append(_row(job_id, take_b, 0, rms=None, status=FrameStatus.FAILED))
        rows.append(_row(job_id, take_b, 1, rms=99.0, status=FrameStatus.FAILED))
        rows.append(_row(job_id, take_b, 2, rms=None, status=FrameStatus.NOT_CONVERGED))
        upsert_frame_results(session, rows, now=T0)
    with sessions() as session:
        progress = job_progress(session, job_id, now=T0)
    total = sum(seeded.frames.values())
    assert progress.frames_total == total
    assert progress.frames_done == 8
    assert progress.frames_failed == 2
    assert progress.frames_remaining == total - 10
    assert progress.fraction == pytest.approx(10 / total)
    stats = progress.residual
    assert stats is not None
    assert stats.count == len(residuals)
    assert stats.mean == pytest.approx(np.mean(residuals))
    assert stats.p50 == pytest.approx(np.percentile(residuals, 50))
    assert stats.p90 == pytest.approx(np.percentile(residuals, 90))
    assert stats.max == 10.0


@pytest.mark.parametrize("count", [1, 2, 3, 10, 11])
def test_percentiles_match_numpy_for_any_count(
    sessions: sessionmaker[Session], seeded: Any, count: int
) -> None:
    values = np.random.default_rng(count).gamma(2.0, 1.5, size=count).tolist()
    with sessions.begin() as session:
        job_id = _job(session, seeded)
        rows = [
            _row(job_id, seeded.take_ids[0], f, rms=v) for f, v in enumerate(values)
        ]
        upsert_frame_results(session, rows, now=T0)
    with sessions() as session:
        stats = job_progress(session, job_id, now=T0).residual
    assert stats is not None
    assert stats.p50 == pytest.approx(np.percentile(values, 50))
    assert stats.p90 == pytest.approx(np.percentile(values, 90))


def test_rate_and_eta_come_from_recent_commits(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    take = seeded.take_ids[0]
    with sessions.begin() as session:
        job_id = _job(session, seeded)
        job = get_job(session, job_id)
        transition(job, JobState.RUNNING)
        job.started_at = T0
        # 10 frames long ago (outside the 5-minute window), then 30 frames in the last 60 s.
        upsert_frame_results(
            session, [_row(job_id, take, f) for f in range(10)], now=T0
        )
        late = T0 + timedelta(minutes=20)
        for i in range(30):
            upsert_frame_results(
                session,
                [_row(job_id, take, 10 + i)],
                now=late + timedelta(seconds=2 * i),
            )
    now = late + timedelta(seconds=60)
    with sessions() as session:
        progress = job_progress(session, job_id, now=now)
        assert progress.frames_per_second == pytest.approx(30 / 300)
        remaining = sum(seeded.frames.values()) - 40
        assert progress.eta_seconds == pytest.approx(remaining / (30 / 300))

        # Shortly after a (re)start the rate divides by the time since the start.
        job = get_job(session, job_id)
        job.started_at = late
        progress = job_progress(session, job_id, now=now)
        assert progress.frames_per_second == pytest.approx(30 / 60)


def test_eta_is_unknown_without_commits_and_zero_when_done(
    sessions: sessionmaker[Session], seeded: Any
) -> None:
    with sessions.begin() as session:
        job_id = _job(session, seeded)
    with sessions() as session:
        progress = job_progress(session, job_id, now=T0)
        assert progress.frames_done == 0 and progress.residual is None
        assert progress.frames_per_second is None and progress.eta_seconds is None
    with sessions.begin() as session:
        rows = [
            _row(job_id, take, f) for take, n in seeded.frames.items() for f in range(n)
        ]
        upsert_frame_results(session, rows, now=T0)
    with sessions() as session:
        progress = job_progress(session, job_id, now=T0 + timedelta(seconds=10))
        assert progress.frames_remaining == 0 and progress.eta_seconds == 0.0
        assert progress.fraction == 1.0
