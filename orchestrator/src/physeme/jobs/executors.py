"""Executors: where shard attempts run. One interface, two engines.

The job loop (:mod:`physeme.jobs.runner`) hands an executor a :class:`ShardTask` and a
``commit`` callback; the executor runs the attempt on one of its slots and reports a
:class:`Finished` (task + :class:`ShardEnd`) from :meth:`Executor.wait`. Both engines run
the same two functions: :func:`~physeme.jobs.shard_run.iter_shard` next to the worker
process and :func:`~physeme.jobs.shard_run.drive_shard` next to the store.

``local`` (:class:`LocalExecutor`, the default): N ``physeme-worker`` processes on this
machine, each owned by a :class:`ModelWorker` and driven by a short-lived thread per
attempt (the work happens in the C++ processes; the threads only move bytes and commit).

``ray`` (:class:`RayExecutor`): one actor per core (``num_cpus=1``), each owning a
``physeme-worker`` process and its loaded model. The actor's ``run`` method is a Ray
streaming generator over ``iter_shard``: results stream back to the driver frame by
frame, and the driver commits them. Why the driver commits rather than the actors: the
store stays private to the orchestrator (actors need no database URL or credentials and
can run where the database is unreachable; SQLite keeps working on a cluster); the lease
check and the per-frame transaction are the same code as locally; and a cluster of
hundreds of actors does not mean hundreds of database connections. The price is one small
object (a few hundred bytes) per frame through Ray, negligible next to a frame's solve.

Ray fault handling: an actor whose node dies (or whose process crashes) surfaces as a
``RayError`` in the driver's stream; the attempt ends :attr:`EndKind.RETRY` (the job
loop releases the shard; its next attempt resumes after the last committed frame), the
actor is replaced by a new one wherever Ray can place it, and a slot only takes work
once its actor has answered ``ready`` — so a lost node shrinks the pool instead of
stranding shards on actors that cannot be scheduled.
"""

from __future__ import annotations

import abc
import logging
import os
import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Self

from physeme.jobs.shard_run import (
    EndKind,
    ShardEnd,
    ShardEvent,
    drive_shard,
    iter_shard,
    run_shard,
)
from physeme.jobs.slots import ModelWorker
from physeme.jobs.tasks import ShardTask
from physeme.settings import WorkerSettings
from physeme.store.results import FrameRow

log = logging.getLogger(__name__)

#: Object store size of a Ray instance this process starts itself, bytes.
DEFAULT_OBJECT_STORE_BYTES = 200 * 1024 * 1024

Commit = Callable[[FrameRow], None]


def _best_effort(what: str, call: Callable[..., object], *args: Any, **kwargs: Any) -> None:
    """Runs a clean-up call whose failure (its actor or node is gone already) changes nothing."""
    try:
        call(*args, **kwargs)
    except Exception as err:  # noqa: BLE001 - a lost actor or node raises many kinds
        log.debug("%s failed: %s", what, err)


@dataclass(frozen=True)
class Finished:
    """An attempt that ended: its task and how."""

    task: ShardTask
    end: ShardEnd


class Executor(abc.ABC):
    """Runs shard attempts on slots; see the module docstring."""

    name: str = "executor"

    @abc.abstractmethod
    def size(self) -> int:
        """Slots it was configured with (some may be unavailable: a lost Ray node)."""

    @abc.abstractmethod
    def free_slots(self) -> int:
        """How many more attempts it can start now."""

    @abc.abstractmethod
    def submit(self, task: ShardTask, commit: Commit) -> None:
        """Starts an attempt on a free slot (call only when :meth:`free_slots` > 0)."""

    @abc.abstractmethod
    def wait(self, timeout: float) -> list[Finished]:
        """Attempts that ended, waiting up to ``timeout`` seconds for the first one."""

    @abc.abstractmethod
    def stop(self, job_id: int | None = None) -> None:
        """Asks the running attempts (of one job, or all) to stop; they end STOPPED."""

    @abc.abstractmethod
    def running(self) -> int:
        """Attempts started and not yet reported by :meth:`wait`."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stops everything and releases the workers."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _worker_settings(settings: WorkerSettings | None, workers: int) -> WorkerSettings:
    base = settings or WorkerSettings()
    if base.threads:
        return base
    # Workers share the machine: split its cores instead of each taking all of them.
    threads = max(1, (os.cpu_count() or 1) // max(1, workers))
    return base.model_copy(update={"threads": threads})


@dataclass
class _Attempt:
    task: ShardTask
    stop: threading.Event = field(default_factory=threading.Event)


class LocalExecutor(Executor):
    """A pool of ``physeme-worker`` processes on this machine.

    Args:
        workers: Processes (slots), at least 1.
        settings: How to start them; ``threads`` 0 (the default) gives each worker an
            equal share of the machine's cores.
        poll_s: How often a running attempt checks its stop flag during a frame.
    """

    name = "local"

    def __init__(
        self, workers: int = 1, settings: WorkerSettings | None = None, *, poll_s: float = 0.1
    ) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        worker_settings = _worker_settings(settings, workers)
        self._idle = [ModelWorker(worker_settings) for _ in range(workers)]
        self._all = list(self._idle)
        self._lock = threading.Lock()
        self._done: queue.Queue[Finished] = queue.Queue()
        self._attempts: dict[int, _Attempt] = {}
        self._threads: list[threading.Thread] = []
        self._poll_s = poll_s

    def size(self) -> int:
        return len(self._all)

    def free_slots(self) -> int:
        with self._lock:
            return len(self._idle)

    def submit(self, task: ShardTask, commit: Commit) -> None:
        with self._lock:
            if not self._idle:
                raise RuntimeError("no free worker")
            worker = self._idle.pop()
            attempt = _Attempt(task)
            self._attempts[task.shard_id] = attempt

        def run() -> None:
            try:
                end = run_shard(worker, task, commit, attempt.stop.is_set, poll_s=self._poll_s)
            except Exception as err:  # a bug must not strand the shard as running
                log.exception("shard %s attempt crashed", task.shard_id)
                end = ShardEnd(EndKind.RETRY, f"executor error: {err!r}")
            with self._lock:
                self._idle.append(worker)
            self._done.put(Finished(task, end))

        thread = threading.Thread(target=run, name=f"shard-{task.shard_id}", daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()

    def wait(self, timeout: float) -> list[Finished]:
        finished: list[Finished] = []
        try:
            finished.append(self._done.get(timeout=timeout))
            while True:
                finished.append(self._done.get_nowait())
        except queue.Empty:
            pass
        with self._lock:
            for item in finished:
                self._attempts.pop(item.task.shard_id, None)
        return finished

    def stop(self, job_id: int | None = None) -> None:
        with self._lock:
            for attempt in self._attempts.values():
                if job_id is None or attempt.task.job_id == job_id:
                    attempt.stop.set()

    def running(self) -> int:
        with self._lock:
            return len(self._attempts)

    def close(self) -> None:
        self.stop()
        for thread in self._threads:
            thread.join(timeout=30)
        for worker in self._all:
            worker.close()


# --- Ray -----------------------------------------------------------------------------


class _ShardActorImpl:
    """The body of the Ray actor: a ModelWorker and the stop flags of its attempts."""

    def __init__(self, settings: dict[str, Any]) -> None:
        self.worker = ModelWorker(WorkerSettings(**settings))
        self._stops: dict[int, threading.Event] = {}

    def ready(self) -> dict[str, Any]:
        import ray

        return {"node_id": ray.get_runtime_context().get_node_id(), "pid": os.getpid()}

    def run(self, task: ShardTask) -> Iterator[ShardEvent]:
        stop = threading.Event()
        self._stops[task.shard_id] = stop
        try:
            yield from iter_shard(self.worker, task, stop.is_set)
        finally:
            self._stops.pop(task.shard_id, None)

    def stop(self, shard_id: int) -> None:
        flag = self._stops.get(shard_id)
        if flag is not None:
            flag.set()

    def close(self) -> None:
        self.worker.close()


_ACTOR_CLASS: Any = None


def _actor_class() -> Any:
    """The Ray actor class (made on first use, so importing this module needs no Ray)."""
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:
        import ray

        class ShardActor(_ShardActorImpl):
            @ray.method(num_returns="streaming")
            def run(self, task: ShardTask) -> Iterator[ShardEvent]:  # type: ignore[override]
                yield from super().run(task)

        # Two threads: one runs an attempt, the other can deliver stop() meanwhile.
        remote: Any = ray.remote
        _ACTOR_CLASS = remote(num_cpus=1, max_concurrency=2)(ShardActor)
    return _ACTOR_CLASS


@dataclass
class _ActorSlot:
    handle: Any
    ready_ref: Any
    ready: bool = False
    dead: bool = False
    attempt: _Attempt | None = None
    info: dict[str, Any] = field(default_factory=dict)


class RayExecutor(Executor):
    """One Ray actor per slot, each owning a ``physeme-worker`` process.

    Args:
        workers: Actors (one CPU each).
        address: An existing cluster (``host:port`` or ``auto``); None starts a Ray
            instance in this process, sized to ``workers`` CPUs.
        settings: How actors start their workers (``threads`` 0 becomes 1: one core each).
        object_store_bytes: Object store of a Ray instance started here.
    """

    name = "ray"

    def __init__(
        self,
        workers: int = 1,
        *,
        address: str | None = None,
        settings: WorkerSettings | None = None,
        object_store_bytes: int = DEFAULT_OBJECT_STORE_BYTES,
    ) -> None:
        import ray

        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self._ray = ray
        self._owns_ray = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(
                    num_cpus=workers,
                    object_store_memory=object_store_bytes,
                    include_dashboard=False,
                    logging_level=logging.WARNING,
                    log_to_driver=False,
                )
            self._owns_ray = True
        base = settings or WorkerSettings()
        fields = base.model_dump(exclude_unset=True, mode="json")
        fields["threads"] = base.threads or 1
        self._worker_fields = fields
        self._lock = threading.Lock()
        self._done: queue.Queue[Finished] = queue.Queue()
        self._slots = [self._new_slot() for _ in range(workers)]
        self._threads: list[threading.Thread] = []

    def _new_slot(self) -> _ActorSlot:
        handle = _actor_class().options(scheduling_strategy="SPREAD").remote(self._worker_fields)
        return _ActorSlot(handle=handle, ready_ref=handle.ready.remote())

    def _refresh(self) -> None:
        """Marks actors that answered ready; replaces dead idle ones."""
        ray = self._ray
        with self._lock:
            for index, slot in enumerate(self._slots):
                if slot.dead and slot.attempt is None:
                    _best_effort("killing a lost actor", ray.kill, slot.handle, no_restart=True)
                    log.warning("replacing lost Ray actor %s", slot.info or index)
                    self._slots[index] = slot = self._new_slot()
                if slot.ready or slot.dead:
                    continue
                done, _ = ray.wait([slot.ready_ref], timeout=0)
                if done:
                    try:
                        slot.info = ray.get(slot.ready_ref)
                        slot.ready = True
                    except ray.exceptions.RayError as err:
                        log.warning("Ray actor failed to start: %s", err)
                        slot.dead = True

    def size(self) -> int:
        return len(self._slots)

    def free_slots(self) -> int:
        self._refresh()
        with self._lock:
            return sum(1 for s in self._slots if s.ready and not s.dead and s.attempt is None)

    def submit(self, task: ShardTask, commit: Commit) -> None:
        with self._lock:
            slot = next(
                (s for s in self._slots if s.ready and not s.dead and s.attempt is None), None
            )
            if slot is None:
                raise RuntimeError("no free Ray actor")
            attempt = _Attempt(task)
            slot.attempt = attempt
            stream = slot.handle.run.remote(task)

        def run() -> None:
            try:
                end = drive_shard(self._events(slot, stream, task), commit)
            except Exception as err:
                log.exception("shard %s attempt crashed", task.shard_id)
                end = ShardEnd(EndKind.RETRY, f"executor error: {err!r}")
            with self._lock:
                slot.attempt = None
            self._done.put(Finished(task, end))

        thread = threading.Thread(target=run, name=f"ray-shard-{task.shard_id}", daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()

    def _events(self, slot: _ActorSlot, stream: Any, task: ShardTask) -> Iterator[ShardEvent]:
        ray = self._ray
        ended = False
        try:
            for ref in stream:
                event = ray.get(ref)
                ended = isinstance(event, ShardEnd)
                yield event
        except ray.exceptions.RayError as err:
            ended = True
            slot.dead = True
            where = slot.info.get("node_id", "?")
            yield ShardEnd(EndKind.RETRY, f"Ray actor on node {where} lost: {type(err).__name__}")
        finally:
            if not ended:  # the driver stopped listening (lease lost): stop the worker too
                _best_effort("stopping an actor", slot.handle.stop.remote, task.shard_id)

    def wait(self, timeout: float) -> list[Finished]:
        finished: list[Finished] = []
        try:
            finished.append(self._done.get(timeout=timeout))
            while True:
                finished.append(self._done.get_nowait())
        except queue.Empty:
            pass
        self._refresh()
        return finished

    def stop(self, job_id: int | None = None) -> None:
        with self._lock:
            for slot in self._slots:
                attempt = slot.attempt
                if attempt is not None and (job_id is None or attempt.task.job_id == job_id):
                    attempt.stop.set()
                    _best_effort(
                        "stopping an actor", slot.handle.stop.remote, attempt.task.shard_id
                    )

    def running(self) -> int:
        with self._lock:
            return sum(1 for s in self._slots if s.attempt is not None)

    def actors(self) -> list[dict[str, Any]]:
        """Where the ready actors run (node id, pid), for logs and tests."""
        with self._lock:
            return [dict(s.info) for s in self._slots if s.ready and not s.dead]

    def _close_actor(self, handle: Any) -> None:
        self._ray.get(handle.close.remote(), timeout=10)

    def close(self) -> None:
        self.stop()
        for thread in self._threads:
            thread.join(timeout=30)
        ray = self._ray
        for slot in self._slots:
            if slot.ready and not slot.dead:
                _best_effort("closing an actor", self._close_actor, slot.handle)
            _best_effort("killing an actor", ray.kill, slot.handle, no_restart=True)
        if self._owns_ray:
            ray.shutdown()


def make_executor(
    kind: str,
    workers: int = 1,
    *,
    ray_address: str | None = None,
    settings: WorkerSettings | None = None,
) -> Executor:
    """An executor by name: ``local`` or ``ray``."""
    if kind == "local":
        return LocalExecutor(workers, settings)
    if kind == "ray":
        return RayExecutor(workers, address=ray_address, settings=settings)
    raise ValueError(f"unknown executor {kind!r} (use local or ray)")
