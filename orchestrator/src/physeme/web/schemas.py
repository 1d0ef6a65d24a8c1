"""Response bodies of the dashboard's routes (``/v1/dashboard/...``).

The job's own fields come from the REST service's :class:`~physeme.api.schemas.JobPublic`;
these add what only the page needs: shards, workers, the viewer's sequences, physeme
activation curves.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from physeme.api.schemas import JobPublic
from physeme.jobs.states import ShardState


class ShardPublic(BaseModel):
    """One shard of a job: a frame range of one take, and how far it got."""

    id: int
    position: int = Field(description="Index in the job's plan.")
    take_id: int
    take: str = Field(description="The take's name.")
    solve_start: int = Field(description="First frame solved (burn-in starts here).")
    commit_start: int = Field(description="First frame committed.")
    end: int = Field(description="One past the last frame.")
    state: ShardState
    attempts: int = Field(description="Times it was claimed.")
    frames_committed: int = Field(description="Frames of [commit_start, end) committed so far.")
    worker_id: str | None = Field(description="The runner/worker that claimed it last.")
    heartbeat_at: datetime | None
    error: str | None


class WorkerPublic(BaseModel):
    """A worker as seen through the shards it claimed for this job."""

    worker_id: str
    status: Literal["healthy", "stale", "idle"] = Field(
        description="healthy: a running shard heartbeated recently; stale: a running shard "
        "is silent for longer than PHYSEME_WEB_WORKER_STALE_S; idle: nothing running."
    )
    running_shards: int
    finished_shards: int = Field(description="Shards it completed.")
    failed_attempts: int = Field(description="Shards it held that were released or failed.")
    last_heartbeat_at: datetime | None
    heartbeat_age_s: float | None = Field(description="Seconds since its last heartbeat.")


class JobLivePublic(BaseModel):
    """Everything the job view shows at one moment (one event of the live stream)."""

    job: JobPublic
    shards: list[ShardPublic]
    workers: list[WorkerPublic]
    at: datetime = Field(description="When this snapshot was read.")


class SequenceSummaryPublic(BaseModel):
    """A skin sequence the viewer can play."""

    id: str = Field(description="'<root index>/<folder path in the root>', for the routes.")
    name: str
    frame_count: int
    rate_hz: float
    duration_s: float
    vertex_count: int
    triangle_count: int
    muscle_count: int
    source: dict[str, Any]


class PhonePublic(BaseModel):
    """One phone of a sequence's transcript."""

    label: str
    start_s: float
    end_s: float


class SequencePublic(SequenceSummaryPublic):
    """A sequence's manifest and where its arrays are."""

    muscles: list[str]
    phones: list[PhonePublic]
    up: list[float] = Field(description="The model frame's up direction (unit 3-vector).")
    front: list[float] = Field(description="The direction out of the face (unit 3-vector).")
    files: dict[str, str] = Field(
        description="URL of each raw array: triangles (uint32 T×3), positions (float32 "
        "F×V×3, metres), activations (float32 F×M)."
    )


class SequencePagePublic(BaseModel):
    """The sequences found under the configured roots, by id."""

    items: list[SequenceSummaryPublic]
    problems: list[str] = Field(
        description="Folders with a sequence.json that could not be read, and why."
    )


class PhysemeCurvePublic(BaseModel):
    """One physeme's activation curves."""

    position: int = Field(description="Order within the set.")
    take: str
    left_label: str | None
    right_label: str | None
    rate_hz: float
    quality: float
    activations: list[list[float]] = Field(
        description="sample_count × muscle_count, each in its muscle's range ([0, 1]; "
        "[−t, 1 − t] for a resting tone t)."
    )


class PhysemeCurvesPublic(BaseModel):
    """The activation curves of one phone's physemes in the current set."""

    set_version: int
    label: str
    count: int = Field(description="Physemes of this phone in the set.")
    items: list[PhysemeCurvePublic] = Field(description="The first `limit` of them.")
