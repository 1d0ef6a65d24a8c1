"""Typed errors raised when talking to a worker process."""

from __future__ import annotations

from physeme.errors import PhysemeError


class WorkerError(PhysemeError):
    """Base class of every worker failure."""


class WorkerStartError(WorkerError):
    """The worker binary could not be started or did not complete the handshake."""


class WorkerDiedError(WorkerError):
    """The worker process exited while a request was outstanding (or before it)."""

    def __init__(self, message: str, returncode: int | None, stderr_tail: str) -> None:
        detail = f"{message} (exit status {returncode})"
        if stderr_tail:
            detail += f"; last stderr: {stderr_tail}"
        super().__init__(detail)
        self.returncode = returncode
        self.stderr_tail = stderr_tail


class WorkerTimeoutError(WorkerError):
    """No reply within the timeout; the process was killed (a new one starts on demand)."""


class WorkerProtocolError(WorkerError):
    """The worker's output is not a valid frame stream (a bug or a corrupt pipe)."""


class WorkerRequestError(WorkerError):
    """The worker answered a request with an ``Error`` envelope."""

    def __init__(self, code: str, message: str, fatal: bool, request_id: int) -> None:
        super().__init__(f"worker error {code}: {message}")
        self.code = code
        self.worker_message = message
        self.fatal = fatal
        self.request_id = request_id
