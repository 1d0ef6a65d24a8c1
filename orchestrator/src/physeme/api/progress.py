"""A short-lived cache of job progress, for the status route that watchers poll.

:func:`physeme.store.job_progress` aggregates over all of a job's frame results (counts,
residual mean, percentiles, the recent rate): cheap for a few thousand frames, but a
capture session has ~70,000, and every ``physeme jobs show --watch`` polls it. So
``GET /v1/jobs/{id}`` reuses a job's progress for ``ttl_s`` seconds, keyed by the job's
version counter: a state change (cancelled, completed, ...) bumps the version and is
seen at once; only the frame counts, residuals and ETA may lag by up to ``ttl_s``.
Routes that change a job (submit, cancel) always compute afresh.
"""

from __future__ import annotations

import threading
import time

from sqlalchemy.orm import Session

from physeme.store import Job, JobProgress, job_progress

#: Entries kept before expired ones are dropped (and, if still full, all of them).
MAX_ENTRIES = 4096


class ProgressCache:
    """Thread-safe ``job id -> (expiry, job version, progress)``.

    Args:
        ttl_s: How long a job's progress is reused, seconds; 0 turns the cache off.
    """

    def __init__(self, ttl_s: float) -> None:
        self.ttl_s = ttl_s
        self._lock = threading.Lock()
        self._entries: dict[int, tuple[float, int, JobProgress]] = {}

    def get(self, session: Session, job: Job) -> JobProgress:
        """The job's progress, from the cache when it is recent and the job unchanged."""
        if self.ttl_s <= 0:
            return job_progress(session, job.id)
        now = time.monotonic()
        with self._lock:
            entry = self._entries.get(job.id)
        if entry is not None and entry[0] > now and entry[1] == job.version:
            return entry[2]
        progress = job_progress(session, job.id)
        with self._lock:
            if len(self._entries) >= MAX_ENTRIES:
                self._entries = {k: v for k, v in self._entries.items() if v[0] > now}
                if len(self._entries) >= MAX_ENTRIES:
                    self._entries.clear()
            self._entries[job.id] = (now + self.ttl_s, job.version, progress)
        return progress
