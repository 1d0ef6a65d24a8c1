"""One ``physeme-worker`` process, owned by one Python object.

:class:`WorkerProcess` spawns the binary, does the Hello handshake, sends
requests and matches replies by ``request_id``, enforces timeouts, and
restarts the process when it has died. It is the only place in the package
that touches a worker's pipes; every later feature (model loading, forward
simulation, inverse shards) calls :meth:`WorkerProcess.request` or
:meth:`WorkerProcess.stream`.

Threading: one reader thread per process decodes frames from the worker's
stdout into a queue, and one drains stderr into a bounded buffer (so a dying
worker's last words are in the error). Public methods are serialized by a
lock, so a WorkerProcess may be shared between threads, one request at a time.
"""

from __future__ import annotations

import collections
import itertools
import logging
import os
import queue
import subprocess
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

from google.protobuf.message import DecodeError, Message

from physeme import __version__
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker.errors import (
    WorkerDiedError,
    WorkerProtocolError,
    WorkerRequestError,
    WorkerStartError,
    WorkerTimeoutError,
)
from physeme.worker.framing import FrameError, encode_frame, read_frame

log = logging.getLogger(__name__)

SCHEMA_VERSION = pb.SCHEMA_VERSION_CURRENT

# Which Envelope body field carries each request message type.
_BODY_FIELD_OF: dict[str, str] = {
    body_field.message_type.full_name: body_field.name
    for body_field in pb.Envelope.DESCRIPTOR.oneofs_by_name["body"].fields
    if body_field.message_type is not None
}


@dataclass(frozen=True)
class WorkerInfo:
    """What a worker said about itself in its HelloReply."""

    worker_version: str
    schema_version: int
    libraries: dict[str, str]
    threads: int
    pid: int
    max_message_bytes: int


@dataclass
class _Outcome:
    """What the reader thread hands over: an envelope, a framing failure, or EOF."""

    envelope: pb.Envelope | None = None
    failure: str | None = None
    eof: bool = False


@dataclass
class _Process:
    popen: subprocess.Popen[bytes]
    replies: queue.Queue[_Outcome] = field(default_factory=queue.Queue)
    stderr_tail: collections.deque[str] = field(
        default_factory=lambda: collections.deque(maxlen=50)
    )


class WorkerProcess:
    """Owns one physeme-worker process (spawn, send, receive, timeouts, restart).

    Args:
        settings: where the binary is and the default timeouts.
        restart_on_death: start a fresh process when a request finds the old
            one dead. A request that was *in flight* when the process died is
            never re-sent (it may not be idempotent): it raises WorkerDiedError
            and the caller decides.
        extra_args: extra command-line arguments for the binary.
    """

    def __init__(
        self,
        settings: WorkerSettings | None = None,
        *,
        restart_on_death: bool = True,
        extra_args: Sequence[str] = (),
    ) -> None:
        self.settings = settings or WorkerSettings()
        self.restart_on_death = restart_on_death
        self.extra_args = list(extra_args)
        self.restarts = 0
        self._binary = self.settings.resolve_binary()
        self._process: _Process | None = None
        self._info: WorkerInfo | None = None
        self._ids = itertools.count(1)
        self._lock = threading.RLock()

    # -- lifecycle -------------------------------------------------------------
    def start(self) -> WorkerInfo:
        """Starts the process (if not running) and completes the Hello handshake."""
        with self._lock:
            if self._process is not None and self._process.popen.poll() is None:
                assert self._info is not None
                return self._info
            self._spawn()
            try:
                reply = self._exchange(
                    pb.Hello(client_name="physeme", client_version=__version__),
                    timeout=self.settings.start_timeout_s,
                )
            except (WorkerDiedError, WorkerTimeoutError, WorkerRequestError) as err:
                self._kill()
                raise WorkerStartError(
                    f"worker {self._binary} failed its handshake: {err}"
                ) from err
            hello = reply.hello_reply
            if hello.schema_version != SCHEMA_VERSION:
                self._kill()
                raise WorkerStartError(
                    f"worker speaks schema {hello.schema_version}, this orchestrator {SCHEMA_VERSION}"
                )
            self._info = WorkerInfo(
                worker_version=hello.worker_version,
                schema_version=hello.schema_version,
                libraries={lib.name: lib.version for lib in hello.libraries},
                threads=hello.threads,
                pid=hello.pid,
                max_message_bytes=hello.max_message_bytes,
            )
            return self._info

    @property
    def info(self) -> WorkerInfo:
        """The running worker's HelloReply (starts the worker if needed)."""
        return self.start()

    @property
    def pid(self) -> int | None:
        with self._lock:
            return self._process.popen.pid if self._process else None

    def alive(self) -> bool:
        with self._lock:
            return self._process is not None and self._process.popen.poll() is None

    def close(self, timeout: float = 5.0) -> int | None:
        """Asks the worker to shut down; kills it after ``timeout``. Returns its exit status."""
        with self._lock:
            proc = self._process
            if proc is None:
                return None
            if proc.popen.poll() is None:
                try:
                    self._exchange(pb.Shutdown(), timeout=timeout)
                except (WorkerDiedError, WorkerTimeoutError, WorkerRequestError):
                    pass
                try:
                    proc.popen.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    proc.popen.kill()
                    proc.popen.wait()
            self._process = None
            self._info = None
            return proc.popen.returncode

    def kill(self) -> None:
        """Kills the process at once (tests and cancellation use this)."""
        with self._lock:
            self._kill()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- requests --------------------------------------------------------------
    def request(self, body: Message, timeout: float | None = None) -> pb.Envelope:
        """Sends one request and returns its reply envelope.

        Raises:
            WorkerRequestError: the worker answered with an Error envelope.
            WorkerDiedError: the process exited before replying.
            WorkerTimeoutError: no reply in time (the process is killed).
        """
        with self._lock:
            self._ensure_running()
            return self._exchange(body, timeout=timeout or self.settings.request_timeout_s)

    def stream(
        self, body: Message, is_last: Any, timeout_per_reply: float | None = None
    ) -> Iterator[pb.Envelope]:
        """Sends one request and yields its replies until ``is_last(reply)`` is true.

        For streamed requests (a forward simulation, an inverse shard) whose
        worker emits one envelope per frame and a final one.
        """
        with self._lock:
            self._ensure_running()
            request_id = self._send(body)
            timeout = timeout_per_reply or self.settings.request_timeout_s
            while True:
                reply = self._receive(request_id, timeout)
                yield reply
                if is_last(reply):
                    return

    def send_raw(self, data: bytes) -> None:
        """Writes raw bytes to the worker's stdin (for protocol robustness tests)."""
        with self._lock:
            self._ensure_running()
            assert self._process is not None
            self._write(data)

    def receive_any(self, timeout: float) -> pb.Envelope:
        """Returns the next envelope the worker sends, whatever its request id."""
        with self._lock:
            return self._next_outcome(timeout)

    # -- internals -------------------------------------------------------------
    def _ensure_running(self) -> None:
        if self._process is not None and self._process.popen.poll() is None:
            return
        if self._process is not None:
            if not self.restart_on_death:
                proc = self._process
                raise WorkerDiedError(
                    "worker is not running", proc.popen.returncode, self._tail(proc)
                )
            log.warning(
                "worker pid %s exited with %s; starting a new one",
                self._process.popen.pid,
                self._process.popen.returncode,
            )
            self.restarts += 1
            self._process = None
        self.start()

    def _spawn(self) -> None:
        args = [str(self._binary), "--max-message-bytes", str(self.settings.max_message_bytes)]
        if self.settings.threads:
            args += ["--threads", str(self.settings.threads)]
        args += self.extra_args
        # (The worker keeps CHOLMOD's BLAS single-threaded itself: see SparseCholesky.)
        try:
            popen = subprocess.Popen(
                args,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                bufsize=0,
            )
        except OSError as err:
            raise WorkerStartError(f"cannot start {self._binary}: {err}") from err
        proc = _Process(popen=popen)
        assert popen.stdout is not None and popen.stderr is not None
        threading.Thread(
            target=self._read_replies,
            args=(popen.stdout, proc, self.settings.max_message_bytes),
            name=f"worker-{popen.pid}-stdout",
            daemon=True,
        ).start()
        threading.Thread(
            target=self._read_stderr,
            args=(popen.stderr, proc),
            name=f"worker-{popen.pid}-stderr",
            daemon=True,
        ).start()
        self._process = proc
        self._info = None

    @staticmethod
    def _read_replies(stdout: IO[bytes], proc: _Process, max_bytes: int) -> None:
        try:
            while True:
                payload = read_frame(stdout, max_bytes)  # type: ignore[arg-type]
                if payload is None:
                    proc.replies.put(_Outcome(eof=True))
                    return
                envelope = pb.Envelope()
                try:
                    envelope.ParseFromString(payload)
                except DecodeError:
                    proc.replies.put(
                        _Outcome(failure="worker sent a frame that is not an Envelope")
                    )
                    return
                proc.replies.put(_Outcome(envelope=envelope))
        except FrameError as err:
            proc.replies.put(_Outcome(failure=f"worker output: {err}", eof=err.truncated))
        except (OSError, ValueError) as err:
            proc.replies.put(_Outcome(failure=f"reading worker output failed: {err}", eof=True))

    @staticmethod
    def _read_stderr(stderr: IO[bytes], proc: _Process) -> None:
        for raw in iter(stderr.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip()
            proc.stderr_tail.append(line)
            log.debug("worker %s: %s", proc.popen.pid, line)

    def _tail(self, proc: _Process, lines: int = 5) -> str:
        # Give the stderr thread a moment to drain the last words of a dying process.
        deadline = time.monotonic() + 0.5
        while proc.popen.stderr is not None and time.monotonic() < deadline:
            if proc.popen.poll() is not None:
                time.sleep(0.05)
                break
            time.sleep(0.01)
        return " | ".join(list(proc.stderr_tail)[-lines:])

    def _kill(self) -> None:
        if self._process is not None and self._process.popen.poll() is None:
            self._process.popen.kill()
            self._process.popen.wait()

    def _envelope(self, body: Message) -> tuple[int, pb.Envelope]:
        field_name = _BODY_FIELD_OF.get(body.DESCRIPTOR.full_name)
        if field_name is None:
            raise TypeError(f"{body.DESCRIPTOR.full_name} is not an Envelope body")
        request_id = next(self._ids)
        envelope = pb.Envelope(schema_version=SCHEMA_VERSION, request_id=request_id)
        getattr(envelope, field_name).CopyFrom(body)
        return request_id, envelope

    def _write(self, data: bytes) -> None:
        assert self._process is not None and self._process.popen.stdin is not None
        try:
            self._process.popen.stdin.write(data)
            self._process.popen.stdin.flush()
        except (BrokenPipeError, OSError) as err:
            proc = self._process
            proc.popen.wait(timeout=5)
            raise WorkerDiedError(
                f"worker closed its input ({err})", proc.popen.returncode, self._tail(proc)
            ) from err

    def _send(self, body: Message) -> int:
        request_id, envelope = self._envelope(body)
        self._write(encode_frame(envelope.SerializeToString()))
        return request_id

    def _exchange(self, body: Message, timeout: float) -> pb.Envelope:
        request_id = self._send(body)
        return self._receive(request_id, timeout)

    def _next_outcome(self, timeout: float) -> pb.Envelope:
        proc = self._process
        if proc is None:
            raise WorkerDiedError("worker is not running", None, "")
        try:
            outcome = proc.replies.get(timeout=timeout)
        except queue.Empty:
            self._kill()
            raise WorkerTimeoutError(
                f"no reply from worker pid {proc.popen.pid} within {timeout:.1f} s; killed it"
            ) from None
        if outcome.envelope is not None:
            return outcome.envelope
        if outcome.eof:
            try:
                proc.popen.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait()
            raise WorkerDiedError(
                outcome.failure or "worker exited", proc.popen.returncode, self._tail(proc)
            )
        self._kill()
        raise WorkerProtocolError(outcome.failure or "unreadable worker output")

    def _receive(self, request_id: int, timeout: float) -> pb.Envelope:
        deadline = time.monotonic() + timeout
        while True:
            envelope = self._next_outcome(max(deadline - time.monotonic(), 0.001))
            if envelope.HasField("error") and envelope.request_id in (0, request_id):
                err = envelope.error
                raise WorkerRequestError(
                    pb.Error.Code.Name(err.code), err.message, err.fatal, envelope.request_id
                )
            if envelope.request_id == request_id:
                return envelope
            log.warning(
                "dropping a reply to request %s (waiting for %s)", envelope.request_id, request_id
            )


def ping(worker: WorkerProcess, count: int = 3, payload_bytes: int = 64) -> list[float]:
    """Round-trip times in seconds of ``count`` Ping requests (payload echoed and checked)."""
    times: list[float] = []
    payload = os.urandom(payload_bytes)
    for nonce in range(1, count + 1):
        started = time.perf_counter()
        reply = worker.request(pb.Ping(nonce=nonce, payload=payload))
        elapsed = time.perf_counter() - started
        if reply.pong.nonce != nonce or reply.pong.payload != payload:
            raise WorkerProtocolError(f"pong {reply.pong.nonce} does not echo ping {nonce}")
        times.append(elapsed)
    return times


def default_worker_binary() -> Path:
    """The binary WorkerProcess would start with the current settings."""
    return WorkerSettings().resolve_binary()
