"""The job loop: plan, claim, dispatch, commit, retry, cancel, settle.

:class:`JobRunner` drives one job at a time through an :class:`~physeme.jobs.executors.Executor`::

    pending ──plan shards──▶ running ──every shard completed──▶ completed
    crashed ──resume───────▶ running ──a shard out of attempts─▶ failed (others cancelled)
                                     ──cancelled (REST API)────▶ cancelled (attempts stopped)

It owns every transaction: the store functions it calls never commit. Per frame, the
attempt's thread commits one row in its own short transaction (``commit_shard_frames``:
upsert + ``last_committed_frame`` + heartbeat, refused once the shard is not held by that
attempt). The loop itself claims shards into free slots, settles each ended attempt
(complete the shard; release it for a retry, counting attempts; or fail the job), polls
the job's state so a cancellation made through the REST API stops the attempts within
``poll_s`` (plus the time to kill a worker in mid-frame), heartbeats running shards, and
finally moves the job to its terminal state with :func:`~physeme.jobs.transition`.

Restart safety: :meth:`JobRunner.recover` (called once when a runner starts) marks jobs
left ``running`` as ``crashed`` and releases their shards and any stale ones; the runner
then resumes crashed jobs like pending ones, and every shard resumes after its last
committed frame. One runner per store: recovery assumes no other runner is alive.
"""

from __future__ import annotations

import itertools
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.exc import StaleDataError

from physeme.errors import PhysemeError
from physeme.jobs.errors import InvalidTransitionError, ShardPlanError
from physeme.jobs.executors import Executor, Finished
from physeme.jobs.planner import CostModel, plan_shards
from physeme.jobs.shard_run import EndKind
from physeme.jobs.states import JobState, ShardState, transition
from physeme.jobs.tasks import ShardTask, prepare_shard_task
from physeme.store import (
    JobProgress,
    NotFoundError,
    ShardLeaseError,
    StoreError,
    cancel_shards,
    claim_shard,
    commit_shard_frames,
    complete_shard,
    create_shards,
    get_job,
    heartbeat_shard,
    job_progress,
    list_shards,
    mark_interrupted_jobs,
    release_shard,
    release_stale_shards,
    shard_state_counts,
)
from physeme.store.models import Job
from physeme.store.results import FrameRow

log = logging.getLogger(__name__)

#: The kind of job this runner runs (``Job.kind``).
INVERSE_KIND = "inverse"

#: Why recovery marks a job crashed.
INTERRUPTED_REASON = "the runner stopped while the job ran; it resumes from its last frames"


class RunnerSettings(BaseSettings):
    """How the job loop behaves (environment prefix ``PHYSEME_RUNNER_``)."""

    model_config = SettingsConfigDict(env_prefix="PHYSEME_RUNNER_", env_file=".env", extra="ignore")

    max_attempts: int = Field(
        default=3, ge=1, description="Attempts a shard gets before the job fails."
    )
    poll_s: float = Field(
        default=0.25, gt=0, description="Seconds between looks at the job's state (cancel)."
    )
    heartbeat_interval_s: float = Field(
        default=10.0, gt=0, description="Seconds between heartbeats of running shards."
    )
    heartbeat_timeout_s: float = Field(
        default=120.0, gt=0, description="A running shard silent this long is released."
    )
    reply_timeout_s: float = Field(
        default=600.0, gt=0, description="Longest solve of one frame before the worker is killed."
    )
    shards_per_worker: int = Field(
        default=2, ge=1, description="Shards planned per worker when a job names no count."
    )
    seconds_per_frame: float = Field(
        default=1.0, gt=0, description="Estimated cost of one frame, for target_shard_seconds."
    )
    idle_poll_s: float = Field(
        default=2.0, gt=0, description="Seconds `runner serve` waits between looks for jobs."
    )


@dataclass(frozen=True)
class RecoveryReport:
    """What :meth:`JobRunner.recover` did: jobs marked crashed, shards released."""

    crashed_job_ids: list[int]
    released_shard_ids: list[int]


def default_runner_id() -> str:
    """``host:pid:random``: names this runner in shard leases."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


class JobRunner:
    """Runs jobs from the store on an executor; see the module docstring.

    Args:
        sessions: Session factory of the store.
        executor: Where attempts run (the runner does not close it).
        settings: Loop settings; default from the environment.
        runner_id: Names this runner in leases (default :func:`default_runner_id`).
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        executor: Executor,
        settings: RunnerSettings | None = None,
        *,
        runner_id: str | None = None,
    ) -> None:
        self.sessions = sessions
        self.executor = executor
        self.settings = settings or RunnerSettings()
        self.runner_id = runner_id or default_runner_id()
        self._attempt_ids = itertools.count(1)

    # -- start-up --------------------------------------------------------------------
    def recover(self) -> RecoveryReport:
        """Marks running jobs crashed and releases their and any stale shards."""
        with self.sessions.begin() as session:
            jobs = mark_interrupted_jobs(
                session, reason=INTERRUPTED_REASON, max_attempts=self.settings.max_attempts
            )
            stale = release_stale_shards(
                session,
                heartbeat_timeout=timedelta(seconds=self.settings.heartbeat_timeout_s),
                max_attempts=self.settings.max_attempts,
            )
            report = RecoveryReport([j.id for j in jobs], [s.id for s in stale])
        if report.crashed_job_ids:
            log.warning("jobs %s were interrupted; they will resume", report.crashed_job_ids)
        return report

    def next_job(self) -> int | None:
        """The oldest job waiting to run (pending or crashed), if any."""
        with self.sessions() as session:
            statement = (
                select(Job.id)
                .where(
                    Job.kind == INVERSE_KIND,
                    Job.state.in_([JobState.PENDING, JobState.CRASHED]),
                )
                .order_by(Job.created_at, Job.id)
                .limit(1)
            )
            return session.scalars(statement).first()

    def start_job(self, job_id: int) -> JobState:
        """Plans a pending job's shards and moves it (or a crashed one) to running.

        Returns:
            The job's state afterwards: ``running``, or the state that stops it from
            running (terminal, or ``failed`` when its shards cannot be planned).

        Raises:
            NotFoundError: No such job.
            PhysemeError: The job is not an inverse job.
        """
        with self.sessions.begin() as session:
            job = get_job(session, job_id, for_update=True)
            if job.kind != INVERSE_KIND:
                raise PhysemeError(
                    f"job {job_id} is a {job.kind} job; the runner runs inverse jobs"
                )
            state = JobState(job.state)
            if state is JobState.PENDING:
                try:
                    self._plan(session, job)
                except (ShardPlanError, StoreError, ValueError) as err:
                    transition(job, JobState.FAILED, reason=f"planning shards failed: {err}")
                    return JobState.FAILED
                transition(job, JobState.RUNNING)
            elif state is JobState.CRASHED:
                transition(job, JobState.RUNNING)
            return JobState(job.state)

    def _plan(self, session: Session, job: Job) -> None:
        if list_shards(session, job.id):
            return  # planned by an earlier start that did not get to run
        options = dict(job.options or {})
        shard_count = options.get("shard_count")
        target = options.get("target_shard_seconds")
        if shard_count is None and target is None:
            shard_count = self.executor.size() * self.settings.shards_per_worker
        plan = plan_shards(
            {take.id: take.frame_count for take in job.takes},
            cost=CostModel(seconds_per_frame=self.settings.seconds_per_frame),
            shard_count=shard_count,
            target_cost=target,
            burn_in_frames=int(options.get("burn_in_frames", 5)),
        )
        create_shards(session, job, plan)

    # -- the loop --------------------------------------------------------------------
    def run_job(
        self,
        job_id: int,
        *,
        stop: threading.Event | None = None,
        on_progress: Callable[[JobProgress], None] | None = None,
        progress_interval_s: float = 1.0,
    ) -> JobState:
        """Runs a job until it is completed, failed or cancelled (or ``stop`` is set).

        Args:
            job_id: A pending, crashed or running job.
            stop: Set it to stop early: the attempts stop, their shards go back to
                pending, the job is marked crashed (the next runner resumes it).
            on_progress: Called about every ``progress_interval_s`` with the job's progress.

        Returns:
            The job's state at the end.
        """
        state = self.start_job(job_id)
        if state is not JobState.RUNNING:
            return state
        running: dict[int, ShardTask] = {}
        stopping = False
        last_heartbeat = last_progress = time.monotonic()
        while True:
            state = self._job_state(job_id)
            if not stopping and (state is not JobState.RUNNING or (stop and stop.is_set())):
                # Cancelled or failed through the API, or shutting down: stop the attempts.
                self.executor.stop(job_id)
                stopping = True
            if not stopping:
                self._fill_slots(job_id, running)
            for finished in self.executor.wait(self.settings.poll_s):
                running.pop(finished.task.shard_id, None)
                failure = self._settle_attempt(finished, shutting_down=stopping)
                if failure is not None and not stopping:
                    self._fail_job(job_id, failure)
                    self.executor.stop(job_id)
                    stopping = True
            now = time.monotonic()
            if running and now - last_heartbeat >= self.settings.heartbeat_interval_s:
                self._heartbeat(running)
                last_heartbeat = now
            if on_progress is not None and now - last_progress >= progress_interval_s:
                last_progress = now
                with self.sessions() as session:
                    on_progress(job_progress(session, job_id))
            if running:
                continue
            if stopping:
                return self._finish_stopped(job_id, stop)
            if self._nothing_left(job_id):
                return self._settle_job(job_id)

    def serve(
        self, stop: threading.Event, *, on_job: Callable[[int, JobState], None] | None = None
    ) -> None:
        """Runs pending and crashed jobs one after another until ``stop`` is set."""
        self.recover()
        while not stop.is_set():
            job_id = self.next_job()
            if job_id is None:
                stop.wait(self.settings.idle_poll_s)
                continue
            state = self.run_job(job_id, stop=stop)
            if on_job is not None:
                on_job(job_id, state)

    # -- pieces ----------------------------------------------------------------------
    def _job_state(self, job_id: int) -> JobState:
        with self.sessions() as session:
            value = session.scalar(select(Job.state).where(Job.id == job_id))
        if value is None:
            raise NotFoundError(f"job {job_id} not found")
        return JobState(value)

    def _fill_slots(self, job_id: int, running: dict[int, ShardTask]) -> None:
        while self.executor.free_slots() > 0:
            task = self._claim(job_id)
            if task is None:
                return
            running[task.shard_id] = task
            self.executor.submit(task, self._committer(task))

    def _claim(self, job_id: int) -> ShardTask | None:
        """Claims the next pending shard and prepares its task; None when none is left."""
        while True:
            holder = f"{self.runner_id}/{next(self._attempt_ids)}"
            with self.sessions.begin() as session:
                shard = claim_shard(session, job_id, holder)
                if shard is None:
                    return None
                try:
                    task = prepare_shard_task(
                        session, shard, reply_timeout_s=self.settings.reply_timeout_s
                    )
                except (PhysemeError, OSError, ValueError) as err:
                    # The inputs themselves are bad: no attempt can succeed.
                    release_shard(
                        session, shard.id, reason=f"cannot prepare: {err}", max_attempts=1
                    )
                    continue
                if task is None:  # every frame was committed by an earlier attempt
                    complete_shard(session, shard.id, holder)
                    continue
                return task

    def _committer(self, task: ShardTask) -> Callable[[FrameRow], None]:
        def commit(row: FrameRow) -> None:
            with self.sessions.begin() as session:
                commit_shard_frames(session, task.shard_id, task.holder, [row])

        return commit

    def _settle_attempt(self, finished: Finished, *, shutting_down: bool) -> str | None:
        """Records how an attempt ended; returns a reason if the job must fail."""
        task, end = finished.task, finished.end
        log.info(
            "shard %s attempt %s: %s after %s frames committed %s",
            task.shard_id,
            task.attempt,
            end.kind,
            end.frames_committed,
            end.message,
        )
        if end.kind is EndKind.LEASE_LOST:
            return None  # cancelled, or released and maybe re-claimed: not ours any more
        try:
            with self.sessions.begin() as session:
                if end.kind is EndKind.COMPLETED:
                    try:
                        complete_shard(session, task.shard_id, task.holder)
                        return None
                    except ShardLeaseError:
                        return None
                    except StoreError as err:  # frames missing: the worker skipped some
                        reason, attempts = str(err), self.settings.max_attempts
                elif end.kind is EndKind.STOPPED:
                    # Not a failure: do not use up an attempt.
                    reason, attempts = end.message or "stopped", task.attempt + 1
                elif end.kind is EndKind.FAILED:
                    reason, attempts = end.message, 1
                else:
                    reason, attempts = end.message, self.settings.max_attempts
                shard = release_shard(
                    session,
                    task.shard_id,
                    reason=reason,
                    max_attempts=attempts,
                    worker_id=task.holder,
                )
                if shard.state is ShardState.FAILED and not shutting_down:
                    return (
                        f"shard {shard.position} (frames {shard.commit_start}-{shard.end - 1} "
                        f"of take {shard.take_id}) failed: {shard.error}"
                    )
                return None
        except (ShardLeaseError, InvalidTransitionError):
            return None  # the job was cancelled meanwhile: the shard is not running

    def _fail_job(self, job_id: int, reason: str) -> None:
        try:
            with self.sessions.begin() as session:
                job = get_job(session, job_id, for_update=True)
                if JobState(job.state).is_terminal():
                    return
                cancel_shards(session, job_id, reason=f"job failed: {reason}")
                transition(job, JobState.FAILED, reason=reason)
        except StaleDataError:
            log.warning("job %s changed while being failed; it is settled by its new state", job_id)

    def _heartbeat(self, running: dict[int, ShardTask]) -> None:
        for task in list(running.values()):
            try:
                with self.sessions.begin() as session:
                    heartbeat_shard(session, task.shard_id, task.holder)
            except ShardLeaseError:
                pass

    def _nothing_left(self, job_id: int) -> bool:
        with self.sessions() as session:
            counts = shard_state_counts(session, job_id)
        if counts[ShardState.RUNNING]:
            # Held by no attempt of ours (a runner that died before recovery saw it).
            with self.sessions.begin() as session:
                release_stale_shards(
                    session,
                    heartbeat_timeout=timedelta(seconds=self.settings.heartbeat_timeout_s),
                    max_attempts=self.settings.max_attempts,
                    job_id=job_id,
                )
            return False
        return counts[ShardState.PENDING] == 0

    def _settle_job(self, job_id: int) -> JobState:
        with self.sessions.begin() as session:
            job = get_job(session, job_id, for_update=True)
            if JobState(job.state).is_terminal():
                return JobState(job.state)
            shards = list_shards(session, job_id)
            failed = [s for s in shards if s.state is ShardState.FAILED]
            if failed:
                first = failed[0]
                transition(
                    job,
                    JobState.FAILED,
                    reason=f"shard {first.position} failed: {first.error}",
                )
            elif any(s.state is ShardState.CANCELLED for s in shards):
                transition(job, JobState.CANCELLED, reason="shards were cancelled")
            else:
                transition(job, JobState.COMPLETED)
            return JobState(job.state)

    def _finish_stopped(self, job_id: int, stop: threading.Event | None) -> JobState:
        with self.sessions.begin() as session:
            job = get_job(session, job_id, for_update=True)
            state = JobState(job.state)
            if state is JobState.RUNNING and stop is not None and stop.is_set():
                for shard in list_shards(session, job_id, states=(ShardState.RUNNING,)):
                    release_shard(
                        session,
                        shard.id,
                        reason="runner stopped",
                        max_attempts=shard.attempts + 1,
                    )
                transition(job, JobState.CRASHED, reason="the runner stopped; it resumes later")
            return JobState(job.state)
