"""The job loop with the local executor, end to end on a tiny real model.

Real parts throughout: the ``physeme-worker`` binary solves every frame, the store is
SQLite or PostgreSQL (the store fixtures), the capture was forward-simulated by the same
worker. Covered: a clean run (every frame exactly once, small residual, the known
activations recovered), a worker killed mid-shard (resume after the last committed frame,
nothing lost, re-solved or duplicated, results equal a clean run), cancellation (stops
within seconds, no writes after), and a runner killed and restarted mid-job.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.jobs import JobState, ShardState, transition
from physeme.jobs.executors import LocalExecutor
from physeme.jobs.runner import JobRunner, RunnerSettings
from physeme.store import cancel_shards, get_job, list_shards
from physeme.store.models import FrameResult
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker


def _load_helpers() -> Any:
    # Under --import-mode=importlib a test cannot import its conftest as a package module.
    name = "physeme_tests_jobs_helpers"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).with_name("conftest.py")
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


_helpers = _load_helpers()
TAKE_FRAMES: int = _helpers.TAKE_FRAMES
Capture = _helpers.Capture
TinyModel = _helpers.TinyModel
submit_job = _helpers.submit_job
assert_same_as_reference = _helpers.assert_same_as_reference
truth_sequence = _helpers.truth_sequence

#: Results of one clean run on SQLite, computed once and shared (job id → arrays).
_reference: dict[str, np.ndarray] = {}

FAST = RunnerSettings(poll_s=0.1, heartbeat_interval_s=1.0)


def results(sessions: sessionmaker[Session], job_id: int) -> dict[str, np.ndarray]:
    """A job's results: frames, activations (F × M), jaw (F × 3), rms (F,)."""
    with sessions() as session:
        rows = list(
            session.scalars(
                select(FrameResult)
                .where(FrameResult.job_id == job_id)
                .order_by(FrameResult.frame)
            )
        )
    return {
        "frame": np.array([r.frame for r in rows]),
        "activations": np.array([r.activations_array() for r in rows]),
        "jaw": np.array([r.jaw_array() for r in rows]),
        "rms": np.array([r.marker_rms_mm for r in rows], dtype=float),
        "committed_at": np.array([r.committed_at.timestamp() for r in rows]),
        "status": np.array([str(r.status) for r in rows]),
    }


def frame_count(sessions: sessionmaker[Session], job_id: int) -> int:
    with sessions() as session:
        return int(
            session.scalar(
                select(func.count())
                .select_from(FrameResult)
                .where(FrameResult.job_id == job_id)
            )
            or 0
        )


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def assert_complete_and_right(res: dict[str, np.ndarray]) -> None:
    """Every frame exactly once, converged, small residual, the truth recovered."""
    assert list(res["frame"]) == list(range(TAKE_FRAMES))
    assert set(res["status"]) == {"converged"}
    assert np.nanmax(res["rms"]) < 0.05  # mm: the synthetic markers are exact
    truth_a, truth_jaw = truth_sequence(TAKE_FRAMES)
    assert np.abs(res["activations"] - truth_a).max() < 0.02
    assert np.abs(res["jaw"][:, 0] - truth_jaw[:, 0]).max() < 0.005


class Background:
    """run_job in a thread, with its result."""

    def __init__(self, runner: JobRunner, job_id: int, **kwargs: Any) -> None:
        self.state: JobState | None = None
        self.error: BaseException | None = None
        self.finished_at: float | None = None

        def run() -> None:
            try:
                self.state = runner.run_job(job_id, **kwargs)
            except BaseException as err:  # noqa: BLE001 - re-raised by join()
                self.error = err
            finally:
                self.finished_at = time.monotonic()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def join(self, timeout: float) -> JobState:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "run_job did not return"
        if self.error is not None:
            raise self.error
        assert self.state is not None
        return self.state


@pytest.fixture
def local2() -> Iterator[LocalExecutor]:
    executor = LocalExecutor(workers=2)
    yield executor
    executor.close()


def reference_results(
    sessions: sessionmaker[Session],
    model: TinyModel,
    capture: Capture,
    executor: LocalExecutor,
) -> dict[str, np.ndarray]:
    """A clean run of the test job (computed once per database kind)."""
    kind = sessions.kw["bind"].dialect.name
    if kind not in _reference:
        job_id = submit_job(sessions, model, capture, f"reference-{kind}")
        assert JobRunner(sessions, executor, FAST).run_job(job_id) is JobState.COMPLETED
        _reference[kind] = results(sessions, job_id)  # type: ignore[assignment]
    return _reference[kind]  # type: ignore[return-value]


def test_local_executor_runs_a_job_end_to_end(
    sessions: sessionmaker[Session],
    tiny_model: TinyModel,
    tiny_capture: Capture,
    local2: LocalExecutor,
) -> None:
    _reference.pop(sessions.kw["bind"].dialect.name, None)
    job_id = submit_job(sessions, tiny_model, tiny_capture, "clean")
    runner = JobRunner(sessions, local2, FAST)
    seen: list[float] = []
    state = runner.run_job(job_id, on_progress=lambda p: seen.append(p.fraction))
    assert state is JobState.COMPLETED
    res = results(sessions, job_id)
    assert_complete_and_right(res)
    with sessions() as session:
        job = get_job(session, job_id)
        assert job.frames_total == TAKE_FRAMES and job.error is None
        shards = list_shards(session, job_id)
        assert [s.state for s in shards] == [ShardState.COMPLETED] * 2
        assert all(s.attempts == 1 for s in shards)
        assert [s.last_committed_frame for s in shards] == [s.end - 1 for s in shards]
        # Both workers were used: the two shards ran side by side.
        assert len({s.worker_id for s in shards}) == 2
    kind = sessions.kw["bind"].dialect.name
    _reference[kind] = res


def test_worker_killed_mid_shard_resumes_after_its_last_committed_frame(
    sessions: sessionmaker[Session],
    tiny_model: TinyModel,
    tiny_capture: Capture,
    local2: LocalExecutor,
) -> None:
    reference = reference_results(sessions, tiny_model, tiny_capture, local2)
    # A worker killed after it has solved its last frame (its replies still in the
    # pipe) ends its attempt normally; try again until the kill lands mid-solve.
    for attempt in range(4):
        job_id = submit_job(
            sessions, tiny_model, tiny_capture, f"killed-worker-{attempt}"
        )
        background = Background(JobRunner(sessions, local2, FAST), job_id)
        wait_for(lambda j=job_id: frame_count(sessions, j) >= 4, 60, "4 committed frames")
        before = results(sessions, job_id)
        busy = [
            w.pid for w in local2._all if w not in local2._idle and w.pid is not None
        ]
        if not busy:  # the job finished first (a loaded machine): try again
            assert background.join(120) is JobState.COMPLETED
            continue
        os.kill(busy[0], signal.SIGKILL)
        assert background.join(120) is JobState.COMPLETED

        # Whether or not the kill interrupted a solve: every frame once, and right.
        res = results(sessions, job_id)
        assert_complete_and_right(res)
        assert_same_as_reference(res, reference)
        # Frames committed before the kill were not solved again (not re-written).
        kept = dict(zip(before["frame"], before["committed_at"], strict=True))
        for frame, stamp in zip(res["frame"], res["committed_at"], strict=True):
            if frame in kept:
                assert stamp == kept[frame], f"frame {frame} was committed twice"
        with sessions() as session:
            shards = list_shards(session, job_id)
            assert all(s.state is ShardState.COMPLETED for s in shards)
            retried = [s for s in shards if s.attempts == 2]
            assert len(retried) <= 1, [(s.attempts, s.error) for s in shards]
        if retried:
            assert "worker died" in (retried[0].error or "")
            break
    else:
        raise AssertionError("no kill landed while a worker was solving in 4 tries")


def test_cancel_stops_within_seconds_and_writes_nothing_after(
    sessions: sessionmaker[Session],
    tiny_model: TinyModel,
    tiny_capture: Capture,
    local2: LocalExecutor,
) -> None:
    job_id = submit_job(sessions, tiny_model, tiny_capture, "cancelled")
    runner = JobRunner(sessions, local2, FAST)
    background = Background(runner, job_id)
    wait_for(lambda: frame_count(sessions, job_id) >= 2, 60, "2 committed frames")
    # What the REST API's cancel does, in one transaction. A shard the fast tiny job
    # completed before it stays completed; every other one is cancelled.
    with sessions.begin() as session:
        job = get_job(session, job_id, for_update=True)
        completed = {
            s.id for s in list_shards(session, job_id) if s.state is ShardState.COMPLETED
        }
        transition(job, JobState.CANCELLED, reason="cancelled by the test")
        cancel_shards(session, job_id)
    cancelled_at = time.monotonic()
    assert background.join(30) is JobState.CANCELLED
    assert background.finished_at is not None
    assert background.finished_at - cancelled_at < 3.0
    written = frame_count(sessions, job_id)
    assert written < TAKE_FRAMES
    time.sleep(1.0)
    assert frame_count(sessions, job_id) == written
    with sessions() as session:
        assert get_job(session, job_id).state is JobState.CANCELLED
        shards = list_shards(session, job_id)
        assert len(completed) < len(shards)
        for shard in shards:
            expected = ShardState.COMPLETED if shard.id in completed else ShardState.CANCELLED
            assert shard.state is expected, (shard.id, shard.state)
    # The workers are idle again and usable by the next job.
    assert local2.free_slots() == 2 and local2.running() == 0


def test_runner_killed_and_restarted_resumes_the_job(
    sessions: sessionmaker[Session],
    tiny_model: TinyModel,
    tiny_capture: Capture,
    local2: LocalExecutor,
) -> None:
    reference = reference_results(sessions, tiny_model, tiny_capture, local2)
    url = sessions.kw["bind"].url.render_as_string(hide_password=False)
    env = {**os.environ, "PHYSEME_STORE_URL": url, "PHYSEME_RUNNER_POLL_S": "0.1"}
    # The tiny job takes about a second: on a loaded machine the runner may finish it
    # before the kill lands; then try again with a new job.
    for attempt in range(4):
        job_id = submit_job(sessions, tiny_model, tiny_capture, f"killed-runner-{attempt}")
        runner_process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "physeme.cli.main",
                "run",
                str(job_id),
                "--workers",
                "2",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,  # its physeme-worker children die with its group
        )
        try:
            wait_for(lambda j=job_id: frame_count(sessions, j) >= 2, 60, "2 committed frames")
        finally:
            os.killpg(runner_process.pid, signal.SIGKILL)
            runner_process.wait(10)
        with sessions() as session:
            if get_job(session, job_id).state is JobState.RUNNING:  # as the dead runner left it
                break
    else:
        raise AssertionError("the runner finished the job before every kill in 4 tries")
    runner = JobRunner(sessions, local2, FAST)
    report = runner.recover()
    assert job_id in report.crashed_job_ids
    assert runner.next_job() == job_id
    assert runner.run_job(job_id) is JobState.COMPLETED
    res = results(sessions, job_id)
    assert_complete_and_right(res)
    assert_same_as_reference(res, reference)


def test_runner_serve_picks_up_submitted_jobs(
    sessions: sessionmaker[Session],
    tiny_model: TinyModel,
    tiny_capture: Capture,
    local2: LocalExecutor,
) -> None:
    # Submitted the way POST /v1/jobs does it: create_job only, no shards, pending.
    job_id = submit_job(sessions, tiny_model, tiny_capture, "served")
    runner = JobRunner(sessions, local2, FAST.model_copy(update={"idle_poll_s": 0.1}))
    stop = threading.Event()
    done: list[tuple[int, JobState]] = []

    def on_job(job: int, state: JobState) -> None:
        done.append((job, state))
        stop.set()

    thread = threading.Thread(
        target=runner.serve, args=(stop,), kwargs={"on_job": on_job}
    )
    thread.start()
    try:
        wait_for(lambda: bool(done), 60, "the served job to finish")
    finally:
        stop.set()
        thread.join(30)
    assert done == [(job_id, JobState.COMPLETED)]
    assert frame_count(sessions, job_id) == TAKE_FRAMES
