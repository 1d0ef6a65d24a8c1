"""Talking to ``physeme-worker`` processes: framing, one process owner, typed errors.

Every feature that needs the C++ side goes through :class:`WorkerProcess`.
"""

from physeme.worker.errors import (
    WorkerDiedError,
    WorkerError,
    WorkerProtocolError,
    WorkerRequestError,
    WorkerStartError,
    WorkerTimeoutError,
)
from physeme.worker.process import WorkerInfo, WorkerProcess

__all__ = [
    "WorkerDiedError",
    "WorkerError",
    "WorkerInfo",
    "WorkerProcess",
    "WorkerProtocolError",
    "WorkerRequestError",
    "WorkerStartError",
    "WorkerTimeoutError",
]
