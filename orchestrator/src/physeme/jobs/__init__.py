"""Inverse jobs: the job and shard state machines and the shard planner.

Pure logic, no database: :mod:`physeme.store` persists jobs and shards, and the job loop
(the engine side) drives them through :func:`transition` and :func:`transition_shard`.
"""

from physeme.jobs.errors import InvalidTransitionError, JobError, ShardPlanError, TerminalStateError
from physeme.jobs.planner import CostModel, PlannedShard, plan_shards
from physeme.jobs.states import (
    JOB_TRANSITIONS,
    SHARD_TRANSITIONS,
    FrameStatus,
    JobState,
    ShardState,
    transition,
    transition_shard,
    utc_now,
)

__all__ = [
    "JOB_TRANSITIONS",
    "SHARD_TRANSITIONS",
    "CostModel",
    "FrameStatus",
    "InvalidTransitionError",
    "JobError",
    "JobState",
    "PlannedShard",
    "ShardPlanError",
    "ShardState",
    "TerminalStateError",
    "plan_shards",
    "transition",
    "transition_shard",
    "utc_now",
]
