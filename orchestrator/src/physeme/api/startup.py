"""What the service does to the store before it takes requests."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import Engine

from physeme.store import make_session_factory, mark_interrupted_jobs, upgrade_to_head

#: Why a job running when the orchestrator stopped is marked crashed.
INTERRUPTED_REASON = "the orchestrator stopped while the job ran; resume or cancel it"


@dataclass(frozen=True)
class StartupReport:
    """What :func:`prepare_store` did.

    Attributes:
        revision: The migration the database is at now.
        interrupted_job_ids: Jobs found running and marked crashed.
    """

    revision: str
    interrupted_job_ids: list[int]


def prepare_store(engine: Engine, *, shard_max_attempts: int) -> StartupReport:
    """Migrates the database to head and marks jobs left running as crashed.

    Call it once when the orchestrator starts (it is the only one, so a job still
    ``running`` in the database lost its runner); their running shards go back to
    pending, or fail if they have had ``shard_max_attempts``.

    Raises:
        MigrationError: The database cannot be migrated.
    """
    revision = upgrade_to_head(engine)
    with make_session_factory(engine).begin() as session:
        jobs = mark_interrupted_jobs(
            session, reason=INTERRUPTED_REASON, max_attempts=shard_max_attempts
        )
        interrupted = [job.id for job in jobs]
    return StartupReport(revision=revision, interrupted_job_ids=interrupted)
