"""A ``physeme-worker`` process with its model loaded: what one executor slot owns.

:class:`ModelWorker` keeps one :class:`~physeme.worker.WorkerProcess` and remembers which
model the *current* process has loaded, so a process that was killed (a cancelled shard,
a crash) and restarted gets the model again before its next task. It implements the
:class:`~physeme.jobs.shard_run.ShardWorker` protocol; a local executor thread and a Ray
actor each own one.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator

from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess

#: Seconds to wait for a model to load (a large face factorizes nothing at load, but reads).
LOAD_TIMEOUT_S = 300.0


class ModelWorker:
    """One worker process and the model it has loaded.

    Args:
        settings: How to start the binary (threads per process, timeouts).

    Thread safety: one thread drives it (ensure_model, stream, kill); any thread may
    call :meth:`interrupt`.
    """

    def __init__(self, settings: WorkerSettings | None = None) -> None:
        self.process = WorkerProcess(settings)
        self._loaded: tuple[int, str] | None = None
        self._pid: int | None = None

    def ensure_model(self, model_path: str) -> None:
        """Starts the process if it is not running and loads ``model_path`` if needed."""
        self.process.start()
        pid = self.process.pid
        assert pid is not None
        self._pid = pid
        if self._loaded != (pid, model_path):
            self._loaded = None
            self.process.request(pb.LoadModel(path=model_path), timeout=LOAD_TIMEOUT_S)
            self._loaded = (pid, model_path)

    def stream(
        self, body: pb.InvertShard, is_last: Callable[[pb.Envelope], bool], timeout: float
    ) -> Iterator[pb.Envelope]:
        """Sends ``body`` and yields its replies (see WorkerProcess.stream)."""
        return self.process.stream(body, is_last, timeout_per_reply=timeout)

    def interrupt(self) -> None:
        """Kills the process now by pid, without the WorkerProcess lock (held by a stream).

        The pid cannot have been reused: the process is only reaped by the thread that
        streams, which is blocked reading its replies until this kill lands.
        """
        pid = self._pid
        if pid is not None:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        """Kills the process (it restarts, and reloads the model, on the next task)."""
        self.process.kill()

    def close(self) -> None:
        """Shuts the process down."""
        self.process.close()

    @property
    def pid(self) -> int | None:
        """The id of the process the last task ran on (read without locks), if any."""
        return self._pid
