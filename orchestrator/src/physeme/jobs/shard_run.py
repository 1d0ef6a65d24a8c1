"""Running one shard attempt: stream ``InvertShard`` replies, commit frame by frame.

Two halves, so that a Ray actor and a local thread share the same code:

* :func:`iter_shard` runs on the machine that owns the ``physeme-worker`` process. It
  sends the task's ``InvertShard`` request and yields one :class:`FrameRow` per frame to
  commit (burn-in frames are dropped), then exactly one :class:`ShardEnd` saying how the
  attempt ended. Worker failures become a ``ShardEnd``, never an exception: a dead or hung
  worker is :attr:`EndKind.RETRY` (the job loop releases the shard; the next attempt
  resumes after the last committed frame), a request the worker rejects is
  :attr:`EndKind.FAILED` (retrying the same input cannot help).
* :func:`drive_shard` runs where the store is. It commits each row (the ``commit``
  callback: one short transaction per frame, which is also the shard's heartbeat) and
  returns the ``ShardEnd``. A commit refused because the shard is no longer held
  (cancelled, or released after a missed heartbeat) ends the attempt as
  :attr:`EndKind.LEASE_LOST`, and closing the event stream stops the worker.

:func:`run_shard` is the two together, for a worker on this machine.

Stopping: ``should_stop`` is checked after every frame, and a watchdog thread checks it
every ``poll_s`` while a frame is being solved; when it turns true mid-frame, the worker
process is killed (the protocol has no way to interrupt a request), so a stop takes
effect within ``poll_s`` plus the time to kill a process. The worker restarts (and
reloads its model) on the next task.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from physeme.jobs.states import FrameStatus
from physeme.jobs.tasks import ShardTask
from physeme.store.errors import ShardLeaseError
from physeme.store.results import FrameRow
from physeme.v1 import worker_pb2 as pb
from physeme.worker.errors import (
    WorkerDiedError,
    WorkerError,
    WorkerRequestError,
    WorkerStartError,
)

#: Worker error codes for which the same request may succeed on a fresh process.
_RETRYABLE_CODES = frozenset({"INTERNAL", "TRUNCATED_MESSAGE", "FRAME_TOO_LARGE"})


class EndKind(enum.StrEnum):
    """How a shard attempt ended."""

    COMPLETED = "completed"
    """Every frame of the task was committed."""
    STOPPED = "stopped"
    """Asked to stop (cancellation, shutdown); the shard's state is the job loop's call."""
    RETRY = "retry"
    """The worker died, hung or garbled its output; retry from the last committed frame."""
    FAILED = "failed"
    """The worker rejected the task itself (bad input); retrying cannot help."""
    LEASE_LOST = "lease_lost"
    """The store refused a commit: this attempt no longer holds the shard."""


@dataclass(frozen=True)
class ShardEnd:
    """The last event of an attempt.

    Attributes:
        kind: How it ended.
        message: Why, in words (empty when completed).
        frames_solved: InverseFrame replies received, burn-in included.
        frames_committed: Rows committed (set by :func:`drive_shard`).
        worker_seconds: Sum of the worker's per-frame solve times, seconds.
        wall_seconds: From the request to this event, seconds.
        last_frame_state: With ``ShardTask.include_states``, the state the worker
            sent with the last frame (its equilibrium at the solution, positions
            included, a not_converged frame's too), else None.
    """

    kind: EndKind
    message: str = ""
    frames_solved: int = 0
    frames_committed: int = 0
    worker_seconds: float = 0.0
    wall_seconds: float = 0.0
    last_frame_state: pb.SimulationState | None = None


ShardEvent = FrameRow | ShardEnd


class ShardWorker(Protocol):
    """What :func:`iter_shard` needs of a worker (see :class:`physeme.jobs.slots.ModelWorker`)."""

    def ensure_model(self, model_path: str) -> None:
        """Starts the process if needed and makes sure it has this model loaded."""

    def stream(
        self, body: pb.InvertShard, is_last: Callable[[pb.Envelope], bool], timeout: float
    ) -> Iterator[pb.Envelope]:
        """Sends a request and yields its replies until ``is_last``."""

    def interrupt(self) -> None:
        """Kills the process now, from any thread, without waiting for locks."""

    def kill(self) -> None:
        """Kills the process (from the thread that streams)."""


def _status(name: str) -> FrameStatus:
    if name == "converged":
        return FrameStatus.CONVERGED
    if name == "not_converged":
        return FrameStatus.NOT_CONVERGED
    return FrameStatus.FAILED


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) and value >= 0 else None


def frame_row(task: ShardTask, frame: pb.InverseFrame) -> FrameRow:
    """The store row of one ``InverseFrame`` reply of ``task``."""
    status = _status(frame.status)
    usable = status is not FrameStatus.FAILED
    head = np.asarray(frame.head_pose, dtype=np.float64)
    return FrameRow(
        job_id=task.job_id,
        take_id=task.take_id,
        frame=int(frame.frame),
        status=status,
        activations=np.asarray(frame.activations, dtype=np.float64),
        jaw=np.asarray(frame.jaw, dtype=np.float64),
        head_pose=head.reshape(4, 4) if head.size == 16 and np.isfinite(head).all() else None,
        marker_rms_mm=_finite_or_none(frame.marker_rms_mm) if usable else None,
        marker_max_mm=_finite_or_none(frame.marker_max_mm) if usable else None,
        lm_iterations=int(frame.lm_iterations),
        newton_iterations=int(frame.newton_iterations),
        seconds=float(frame.seconds),
        shard_id=task.shard_id,
    )


def _is_last(envelope: pb.Envelope) -> bool:
    return envelope.HasField("shard_done")


def iter_shard(
    worker: ShardWorker,
    task: ShardTask,
    should_stop: Callable[[], bool],
    *,
    poll_s: float = 0.1,
) -> Iterator[ShardEvent]:
    """Solves ``task`` on ``worker``; yields the rows to commit, then one ShardEnd.

    Args:
        worker: A worker on this machine.
        task: The attempt.
        should_stop: True once the attempt should stop (thread-safe, cheap).
        poll_s: How often the watchdog looks at ``should_stop`` during a frame, seconds.

    Yields:
        :class:`FrameRow` for every frame in ``[task.commit_start, task.end)``, in order,
        then a :class:`ShardEnd`. Closing the generator early kills the worker process
        (it would otherwise go on solving the rest of the shard).
    """
    started = time.perf_counter()
    solved = 0
    worker_seconds = 0.0

    last_state: pb.SimulationState | None = None

    def end(kind: EndKind, message: str = "") -> ShardEnd:
        return ShardEnd(
            kind=kind,
            message=message,
            frames_solved=solved,
            worker_seconds=worker_seconds,
            wall_seconds=time.perf_counter() - started,
            last_frame_state=last_state,
        )

    if should_stop():
        yield end(EndKind.STOPPED, "stopped before it started")
        return
    try:
        worker.ensure_model(task.model_path)
    except WorkerRequestError as err:
        kind = EndKind.RETRY if err.code in _RETRYABLE_CODES else EndKind.FAILED
        yield end(kind, f"loading model {task.model_path}: {err}")
        return
    except WorkerError as err:  # died, hung, could not start: maybe this machine only
        yield end(EndKind.RETRY, f"worker unavailable: {err}")
        return

    interrupted = threading.Event()
    watching = threading.Event()

    def watchdog() -> None:
        while not watching.wait(poll_s):
            if should_stop():
                interrupted.set()
                worker.interrupt()
                return

    watcher = threading.Thread(target=watchdog, name=f"shard-{task.shard_id}-watchdog", daemon=True)
    finished = False
    replies = worker.stream(task.request(), _is_last, task.reply_timeout_s)
    watcher.start()
    expected = task.commit_start
    try:
        for envelope in replies:
            if envelope.HasField("inverse_frame"):
                frame = envelope.inverse_frame
                solved += 1
                worker_seconds += frame.seconds
                last_state = frame.state if frame.HasField("state") else None
                if frame.burn_in or frame.frame < task.commit_start:
                    continue
                if frame.frame != expected:
                    yield end(
                        EndKind.RETRY,
                        f"worker sent frame {frame.frame} of shard {task.shard_id}, "
                        f"expected {expected}",
                    )
                    return
                yield frame_row(task, frame)
                expected += 1
                if should_stop():
                    interrupted.set()
                    yield end(EndKind.STOPPED, "stopped")
                    return
            elif envelope.HasField("shard_done"):
                finished = True
                if expected != task.end:
                    yield end(
                        EndKind.RETRY,
                        f"worker ended shard {task.shard_id} after frame {expected - 1} "
                        f"of [{task.commit_start}, {task.end})",
                    )
                    return
                yield end(EndKind.COMPLETED)
                return
            else:
                field = envelope.WhichOneof("body")
                yield end(EndKind.RETRY, f"unexpected {field} reply to InvertShard")
                return
    except WorkerDiedError as err:
        if interrupted.is_set():
            yield end(EndKind.STOPPED, "stopped (worker killed mid-frame)")
        else:
            yield end(EndKind.RETRY, f"worker died during shard {task.shard_id}: {err}")
    except WorkerRequestError as err:
        finished = True  # the worker answered (with an error) and waits for the next request
        kind = EndKind.RETRY if err.code in _RETRYABLE_CODES or err.fatal else EndKind.FAILED
        yield end(kind, f"shard {task.shard_id}: {err}")
    except WorkerStartError as err:
        yield end(EndKind.RETRY, f"worker could not start: {err}")
    except WorkerError as err:  # timeout (the worker was killed), protocol error
        if interrupted.is_set():
            yield end(EndKind.STOPPED, "stopped (worker killed mid-frame)")
        else:
            yield end(EndKind.RETRY, f"shard {task.shard_id}: {err}")
    finally:
        watching.set()
        close = getattr(replies, "close", None)
        if close is not None:
            close()  # releases the WorkerProcess lock held by the stream
        if not finished:
            worker.kill()


def drive_shard(events: Iterator[ShardEvent], commit: Callable[[FrameRow], None]) -> ShardEnd:
    """Commits an attempt's rows as they come and returns how it ended.

    Args:
        events: From :func:`iter_shard` (here or on a Ray actor).
        commit: Writes one row durably (its own transaction); raises ShardLeaseError
            when the attempt no longer holds the shard.

    Returns:
        The attempt's ShardEnd with ``frames_committed`` filled in. A lost lease is
        :attr:`EndKind.LEASE_LOST`; a commit that fails otherwise (the database went
        away) is :attr:`EndKind.RETRY`.
    """
    committed = 0
    try:
        for event in events:
            if isinstance(event, ShardEnd):
                return replace(event, frames_committed=committed)
            try:
                commit(event)
            except ShardLeaseError as err:
                return ShardEnd(EndKind.LEASE_LOST, str(err), frames_committed=committed)
            except Exception as err:  # noqa: BLE001 - a broken database must not end the loop
                return ShardEnd(
                    EndKind.RETRY,
                    f"committing frame {event.frame} failed: {err}",
                    frames_committed=committed,
                )
            committed += 1
        return ShardEnd(
            EndKind.RETRY,
            "the worker's replies ended without a result",
            frames_committed=committed,
        )
    finally:
        close = getattr(events, "close", None)
        if close is not None:
            close()


def run_shard(
    worker: ShardWorker,
    task: ShardTask,
    commit: Callable[[FrameRow], None],
    should_stop: Callable[[], bool],
    *,
    poll_s: float = 0.1,
) -> ShardEnd:
    """Runs one attempt on a worker of this machine: :func:`iter_shard` + :func:`drive_shard`."""
    return drive_shard(iter_shard(worker, task, should_stop, poll_s=poll_s), commit)
