"""The pure pieces of the job loop, without a worker binary or Ray.

``iter_shard`` / ``drive_shard`` against a scripted fake worker (burn-in, order, death,
rejection, stop in mid-frame, a lost lease), and ``prepare_shard_task`` against the
store (resume point, warm start, markers in metres in the model's order).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.api.schemas import JobOptions
from physeme.capture.arrays import read_take_arrays
from physeme.jobs import FrameStatus, JobState
from physeme.jobs.executors import Executor, Finished, LocalExecutor
from physeme.jobs.runner import JobRunner, RunnerSettings
from physeme.jobs.shard_run import EndKind, ShardEnd, drive_shard, iter_shard
from physeme.jobs.tasks import (
    ShardTask,
    WarmStart,
    inverse_settings,
    prepare_shard_task,
)
from physeme.store import (
    ShardLeaseError,
    claim_shard,
    commit_shard_frames,
    get_job,
    list_shards,
    release_shard,
)
from physeme.store.results import FrameRow
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerDiedError, WorkerRequestError
from sqlalchemy.orm import Session, sessionmaker


def _load_helpers() -> Any:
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


def make_task(first: int = 0, commit_start: int = 2, end: int = 6) -> ShardTask:
    return ShardTask(
        job_id=1,
        shard_id=7,
        take_id=3,
        attempt=1,
        holder="runner/1",
        model_path="/models/tiny",
        first_frame=first,
        commit_start=commit_start,
        end=end,
        markers_m=np.zeros((end - first, 8, 3)),
    )


def inverse_frame(
    frame: int, burn_in: bool = False, status: str = "converged"
) -> pb.Envelope:
    return pb.Envelope(
        inverse_frame=pb.InverseFrame(
            frame=frame,
            status=status,
            activations=[0.1, 0.2],
            jaw=[0.01, 0.0, 0.0],
            head_pose=list(np.eye(4).ravel()),
            marker_rms_mm=0.01,
            marker_max_mm=0.02,
            lm_iterations=3,
            newton_iterations=5,
            seconds=0.001,
            burn_in=burn_in,
        )
    )


class FakeWorker:
    """Replays a script: envelopes, exceptions, or callables (a slow frame)."""

    def __init__(self, script: list[Any]) -> None:
        self.script = script
        self.loaded: list[str] = []
        self.killed = 0
        self.interrupted = threading.Event()

    def ensure_model(self, model_path: str) -> None:
        self.loaded.append(model_path)

    def stream(
        self,
        body: pb.InvertShard,
        is_last: Callable[[pb.Envelope], bool],
        timeout: float,
    ) -> Iterator[pb.Envelope]:
        for item in self.script:
            if isinstance(item, BaseException):
                raise item
            if callable(item):
                item = item(self)
            yield item
            if is_last(item):
                return

    def interrupt(self) -> None:
        self.interrupted.set()

    def kill(self) -> None:
        self.killed += 1


def shard_done() -> pb.Envelope:
    return pb.Envelope(shard_done=pb.ShardDone(frames=6))


def test_iter_shard_drops_burn_in_and_commits_in_order() -> None:
    script = [inverse_frame(0, True), inverse_frame(1, True)]
    script += [inverse_frame(f) for f in range(2, 6)] + [shard_done()]
    worker = FakeWorker(script)
    committed: list[FrameRow] = []
    end = drive_shard(iter_shard(worker, make_task(), lambda: False), committed.append)
    assert end.kind is EndKind.COMPLETED
    assert end.frames_solved == 6 and end.frames_committed == 4
    assert [r.frame for r in committed] == [2, 3, 4, 5]
    row = committed[0]
    assert (row.job_id, row.take_id, row.shard_id) == (1, 3, 7)
    assert row.status is FrameStatus.CONVERGED and row.head_pose is not None
    assert worker.loaded == ["/models/tiny"] and worker.killed == 0


def test_a_failed_frame_is_committed_as_failed_without_residuals() -> None:
    script = [inverse_frame(2), inverse_frame(3, status="failed_equilibrium")]
    script += [inverse_frame(4), inverse_frame(5), shard_done()]
    committed: list[FrameRow] = []
    end = drive_shard(
        iter_shard(FakeWorker(script), make_task(), lambda: False), committed.append
    )
    assert end.kind is EndKind.COMPLETED
    assert (
        committed[1].status is FrameStatus.FAILED and committed[1].marker_rms_mm is None
    )


def test_worker_death_is_retryable_and_keeps_what_was_committed() -> None:
    script = [inverse_frame(2), inverse_frame(3), WorkerDiedError("eof", -9, "")]
    committed: list[FrameRow] = []
    end = drive_shard(
        iter_shard(FakeWorker(script), make_task(), lambda: False), committed.append
    )
    assert end.kind is EndKind.RETRY and "worker died" in end.message
    assert [r.frame for r in committed] == [2, 3]


def test_a_rejected_request_fails_without_retry() -> None:
    error = WorkerRequestError("INVALID_ARGUMENT", "marker_count is 7", False, 1)
    end = drive_shard(
        iter_shard(FakeWorker([error]), make_task(), lambda: False), print
    )
    assert end.kind is EndKind.FAILED and "marker_count" in end.message


def test_out_of_order_frames_are_a_retry() -> None:
    script = [inverse_frame(2), inverse_frame(4)]
    worker = FakeWorker(script)
    end = drive_shard(iter_shard(worker, make_task(), lambda: False), lambda row: None)
    assert end.kind is EndKind.RETRY and "expected 3" in end.message
    assert worker.killed == 1  # it was still solving the rest


def test_stop_during_a_long_frame_interrupts_the_worker() -> None:
    stop = threading.Event()

    def slow_frame(worker: FakeWorker) -> pb.Envelope:
        # A frame that only "finishes" because the watchdog killed the worker.
        assert worker.interrupted.wait(5), "the watchdog did not interrupt the worker"
        raise WorkerDiedError("killed", -9, "")

    script = [inverse_frame(2), slow_frame]
    worker = FakeWorker(script)
    timer = threading.Timer(0.2, stop.set)
    timer.start()
    started = time.monotonic()
    end = drive_shard(
        iter_shard(worker, make_task(), stop.is_set, poll_s=0.02), lambda r: None
    )
    assert end.kind is EndKind.STOPPED
    assert time.monotonic() - started < 2


def test_a_lost_lease_ends_the_attempt_and_kills_the_worker() -> None:
    worker = FakeWorker([inverse_frame(f) for f in range(2, 6)] + [shard_done()])

    def commit(row: FrameRow) -> None:
        if row.frame == 3:
            raise ShardLeaseError("cancelled")

    end = drive_shard(iter_shard(worker, make_task(), lambda: False), commit)
    assert end.kind is EndKind.LEASE_LOST and end.frames_committed == 1
    assert worker.killed == 1


def test_task_request_carries_markers_settings_and_warm_start() -> None:
    settings = inverse_settings(
        {"temporal_weight": 0.2, "activation_weight": 0.01, "max_newton_iterations": 12}
    )
    assert settings == {
        "temporal_activation_weight": 0.2,
        "small_activation_weight": 0.01,
        "newton": {"max_iterations": 12},
    }
    assert inverse_settings({"equilibrium_tolerance_n": 1e-3, "max_newton_iterations": 9}) == {
        "newton": {"max_iterations": 9, "absolute_tolerance": 1e-3}
    }
    tight = dataclasses.replace(make_task(), settings=inverse_settings({"equilibrium_tolerance_n": 2e-3}))
    assert tight.request().settings.newton.absolute_tolerance == 2e-3
    assert tight.request().settings.newton.max_iterations == 0  # the worker's default
    markers = np.arange(2 * 8 * 3, dtype=float).reshape(2, 8, 3)
    task = dataclasses.replace(
        make_task(first=4, commit_start=4, end=6),
        markers_m=markers,
        settings=settings,
        warm_start=WarmStart(3, np.array([0.1, 0.2]), np.array([0.01, 0, 0])),
    )
    request = task.request()
    assert (request.first_frame, request.frame_count, request.commit_start) == (4, 2, 4)
    assert request.marker_count == 8
    assert np.array_equal(
        np.frombuffer(request.markers, "<f8").reshape(2, 8, 3), markers
    )
    assert request.settings.newton.max_iterations == 12
    assert list(request.warm_start.activations) == pytest.approx([0.1, 0.2])
    assert not request.settings.HasField("contact")  # The flesh alone by default.


def test_the_contact_option_puts_lip_and_teeth_contact_in_the_request() -> None:
    settings = inverse_settings({"contact": True})
    request = dataclasses.replace(
        make_task(first=0, commit_start=0, end=2), settings=settings
    ).request()
    assert request.settings.HasField("contact")
    assert request.settings.contact.self_contact and request.settings.contact.teeth
    assert "contact" not in inverse_settings({"contact": False})


@pytest.mark.parametrize(
    ("option", "policy"),
    [("exact", "EXACT"), ("once", "ONCE_PER_FRAME"), ("reuse", "REUSE_ACROSS_FRAMES")],
)
def test_the_jacobian_option_picks_the_workers_policy(option: str, policy: str) -> None:
    # Through the API's own model, as a submitted job's options arrive.
    options = JobOptions(jacobian=option).model_dump()
    request = dataclasses.replace(
        make_task(first=0, commit_start=0, end=2), settings=inverse_settings(options)
    ).request()
    assert pb.InverseSettings.JacobianPolicy.Name(request.settings.jacobian_policy) == policy
    # Left out: the API's default, reuse.
    assert inverse_settings(JobOptions().model_dump())["jacobian_policy"] == "REUSE_ACROSS_FRAMES"


def test_prepare_shard_task_resumes_after_the_last_usable_committed_frame(
    sessions: sessionmaker[Session], tiny_model: Any, tiny_capture: Any
) -> None:
    job_id = _helpers.submit_job(sessions, tiny_model, tiny_capture, "units")
    with LocalExecutor(1) as executor:
        assert JobRunner(sessions, executor).start_job(job_id) is JobState.RUNNING
    with sessions.begin() as session:
        second = list_shards(session, job_id)[1]
        shard_id, commit_start = second.id, second.commit_start
        assert second.solve_start == commit_start - 3  # the planned burn-in
    # First attempt: everything from the burn-in on.
    with sessions.begin() as session:
        claim_shard(session, job_id, "a")  # the first shard
        shard = claim_shard(session, job_id, "b")
        assert shard is not None and shard.id == shard_id
        task = prepare_shard_task(session, shard)
        assert task is not None
        assert (task.first_frame, task.commit_start, task.warm_start) == (
            commit_start - 3, commit_start, None,
        )  # fmt: skip
        # Markers: metres, in the model's marker order (the take stores them reversed).
        take, _ = read_take_arrays(tiny_capture.path)
        expected = take.positions[commit_start - 3 : task.end, ::-1] * 1e-3
        assert np.allclose(task.markers_m, expected)
    # It commits 5 frames, the last one failed, then dies.
    rows = [
        FrameRow(
            job_id=job_id, take_id=task.take_id, frame=commit_start + i,
            status=FrameStatus.FAILED if i == 4 else FrameStatus.CONVERGED,
            activations=[0.1 * i, 0.0], jaw=[0.001 * i, 0, 0], head_pose=None,
            marker_rms_mm=None if i == 4 else 0.01, marker_max_mm=None if i == 4 else 0.02,
            lm_iterations=1, newton_iterations=1, seconds=0.1,
        )
        for i in range(5)
    ]  # fmt: skip
    with sessions.begin() as session:
        commit_shard_frames(session, shard_id, "b", rows)
        release_shard(session, shard_id, reason="worker died", max_attempts=3)
    with sessions.begin() as session:
        shard = claim_shard(session, job_id, "c")
        assert shard is not None and shard.id == shard_id and shard.attempts == 2
        task = prepare_shard_task(session, shard)
        assert task is not None
        # Solve from after the last usable frame (3rd); the failed 4th is burn-in only.
        assert task.first_frame == commit_start + 4
        assert task.commit_start == commit_start + 5
        assert task.warm_start is not None and task.warm_start.frame == commit_start + 3
        assert task.warm_start.activations == pytest.approx([0.3, 0.0], abs=1e-6)
        assert task.markers_m.shape[0] == task.end - task.first_frame
        assert get_job(session, job_id).state is JobState.RUNNING


class AlwaysDying(Executor):
    """An executor whose every attempt ends as if its worker died at once."""

    name = "dying"

    def __init__(self) -> None:
        self.ended: list[Finished] = []
        self.attempts = 0

    def size(self) -> int:
        return 2

    def free_slots(self) -> int:
        return 2 - len(self.ended)

    def submit(self, task: ShardTask, commit: Callable[[FrameRow], None]) -> None:
        self.attempts += 1
        self.ended.append(Finished(task, ShardEnd(EndKind.RETRY, "worker died: boom")))

    def wait(self, timeout: float) -> list[Finished]:
        ended, self.ended = self.ended, []
        return ended

    def stop(self, job_id: int | None = None) -> None:
        pass

    def running(self) -> int:
        return len(self.ended)

    def close(self) -> None:
        pass


def test_a_shard_out_of_attempts_fails_the_job_with_the_reason(
    sessions: sessionmaker[Session], tiny_model: Any, tiny_capture: Any
) -> None:
    job_id = _helpers.submit_job(sessions, tiny_model, tiny_capture, "dying")
    executor = AlwaysDying()
    runner = JobRunner(sessions, executor, RunnerSettings(max_attempts=3, poll_s=0.01))
    assert runner.run_job(job_id) is JobState.FAILED
    with sessions() as session:
        job = get_job(session, job_id)
        assert job.error is not None
        assert "boom" in job.error and "attempt 3 of 3" in job.error
        states = sorted(str(s.state) for s in list_shards(session, job_id))
        # One shard used its three attempts; the other was cancelled when the job failed
        # (or had failed as well, if both ran out in the same round).
        assert "failed" in states and set(states) <= {"failed", "cancelled"}
    assert executor.attempts <= 6
