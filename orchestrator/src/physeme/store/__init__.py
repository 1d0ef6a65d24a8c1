"""The orchestrator's durable store: SQLAlchemy models, engines, migrations, store functions.

SQLite (WAL) is the embedded default, PostgreSQL is chosen by URL
(:class:`StoreSettings`, ``PHYSEME_STORE_URL``). At start-up::

    engine = make_engine()
    upgrade_to_head(engine)
    sessions = make_session_factory(engine)
    with sessions.begin() as session:      # the caller owns the transaction
        job, created = create_job(session, idempotency_key=..., ...)

Store functions take a session and never commit; they flush when they need ids or want
a constraint to speak now. Errors a user can cause are :class:`StoreError` subclasses.
"""

from physeme.store.catalog import (
    TakeSpec,
    get_capture,
    get_model,
    get_takes,
    register_capture,
    register_model,
)
from physeme.store.engine import make_engine, make_session_factory
from physeme.store.errors import (
    IdempotencyConflictError,
    MigrationError,
    NotFoundError,
    ShardLeaseError,
    StoreError,
)
from physeme.store.jobs import (
    JobFilter,
    JobPage,
    count_jobs,
    create_job,
    create_shards,
    get_job,
    get_job_by_key,
    list_jobs,
    mark_interrupted_jobs,
)
from physeme.store.migrate import current_revision, head_revision, upgrade_to_head
from physeme.store.models import (
    ApiToken,
    Base,
    Capture,
    FrameResult,
    Job,
    Model,
    Shard,
    Take,
    TokenRole,
)
from physeme.store.results import (
    FrameRow,
    JobProgress,
    ResidualStats,
    job_progress,
    list_frame_results,
    upsert_frame_results,
)
from physeme.store.settings import StoreSettings
from physeme.store.shards import (
    cancel_shards,
    claim_shard,
    commit_shard_frames,
    complete_shard,
    get_shard,
    heartbeat_shard,
    last_committed_frame,
    list_shards,
    release_shard,
    release_stale_shards,
    shard_state_counts,
)
from physeme.store.tokens import create_token, list_tokens, revoke_token, verify_token

__all__ = [
    "ApiToken",
    "Base",
    "Capture",
    "FrameResult",
    "FrameRow",
    "IdempotencyConflictError",
    "Job",
    "JobFilter",
    "JobPage",
    "JobProgress",
    "MigrationError",
    "Model",
    "NotFoundError",
    "ResidualStats",
    "Shard",
    "ShardLeaseError",
    "StoreError",
    "StoreSettings",
    "Take",
    "TakeSpec",
    "TokenRole",
    "cancel_shards",
    "claim_shard",
    "commit_shard_frames",
    "complete_shard",
    "count_jobs",
    "create_job",
    "create_shards",
    "create_token",
    "current_revision",
    "get_capture",
    "get_job",
    "get_job_by_key",
    "get_model",
    "get_shard",
    "get_takes",
    "head_revision",
    "heartbeat_shard",
    "job_progress",
    "last_committed_frame",
    "list_frame_results",
    "list_jobs",
    "list_shards",
    "list_tokens",
    "make_engine",
    "make_session_factory",
    "mark_interrupted_jobs",
    "register_capture",
    "register_model",
    "release_shard",
    "release_stale_shards",
    "revoke_token",
    "shard_state_counts",
    "upgrade_to_head",
    "upsert_frame_results",
    "verify_token",
]
