"""Request and response bodies of the REST service, one family per resource.

``*Create`` is what a client sends (``extra="forbid"``: an unknown field is a 422, not a
silent no-op); ``*Public`` is what the service answers. Ids are positive 32-bit integers
(the store's key columns), so no path or body can carry a number the database rejects.
"""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from physeme.jobs.states import FrameStatus, JobState

#: Largest id (the store's INTEGER key columns are 32-bit on PostgreSQL).
MAX_ID = 2**31 - 1
#: Most items one page of a listing may hold.
MAX_PAGE_LIMIT = 200
#: Most frame results one page may hold.
MAX_FRAME_PAGE_LIMIT = 1000

Id = Annotated[int, Field(ge=1, le=MAX_ID)]
#: A take's name: 1 to 200 characters, no control characters.
TakeName = Annotated[
    str, StringConstraints(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]+$")
]
#: A file path in a request: 1 to 1024 characters, no control characters.
RequestPath = Annotated[
    str, StringConstraints(min_length=1, max_length=1024, pattern=r"^[^\x00-\x1f\x7f]+$")
]
#: An idempotency key: 1 to 200 visible ASCII characters.
IDEMPOTENCY_KEY_PATTERN = r"^[\x21-\x7e]+$"
#: Longest idempotency key: the store's MAX_IDEMPOTENCY_KEY (not imported, so that the
#: client side of the schemas does not import the store; a test checks they agree).
IDEMPOTENCY_KEY_MAX = 200

Weight = Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False)]


class JobKind(enum.StrEnum):
    """What a job does."""

    INVERSE = "inverse"
    FORWARD = "forward"


class ErrorDetail(BaseModel):
    """One offending field of an invalid request."""

    loc: list[str | int] = Field(description="Where: e.g. ['body', 'options', 'burn_in_frames'].")
    message: str = Field(description="What is wrong with it.")


class ErrorInfo(BaseModel):
    """What went wrong."""

    code: str = Field(description="Stable word for programs, e.g. 'job_terminal'.")
    message: str = Field(description="For people: what went wrong and what to do.")
    details: list[ErrorDetail] | None = Field(
        default=None, description="The offending fields (422 only)."
    )


class ErrorBody(BaseModel):
    """The body of every error response."""

    error: ErrorInfo


class JacobianPolicy(enum.StrEnum):
    """How often the inverse's Jacobian gets fresh sensitivities (``JobOptions.jacobian``)."""

    EXACT = "exact"
    ONCE = "once"
    REUSE = "reuse"


class JobOptions(BaseModel):
    """Solver and sharding options of a job; every field is optional and bounded.

    Options are part of a submission's identity: the stored job keeps them with the
    defaults filled in, so leaving an option out and giving its default are the same.
    """

    model_config = ConfigDict(extra="forbid")

    temporal_weight: Weight = Field(
        default=0.1, description="α of the temporal regulariser √α (a − a_prev)."
    )
    activation_weight: Weight = Field(
        default=0.01, description="β of the small-activation regulariser √β a."
    )
    jaw_prior_weight: Weight = Field(default=1.0, description="Weight of the jaw prior.")
    max_lm_iterations: int = Field(
        default=50, ge=1, le=1000, description="Levenberg-Marquardt iterations per frame."
    )
    max_newton_iterations: int = Field(
        default=30, ge=1, le=1000, description="Newton iterations per equilibrium solve."
    )
    equilibrium_tolerance_n: float | None = Field(
        default=None,
        gt=0.0,
        le=10.0,
        allow_inf_nan=False,
        description="Force tolerance of every equilibrium solve, N over the free nodes "
        "(absent: the worker's 0.25 N, which moves the face's markers ~0.007 mm from the "
        "exact equilibrium, far below 0.5 mm marker noise). "
        "Smaller costs Newton iterations and makes a shard resumed after a crash repeat an "
        "uninterrupted run more exactly (on a small, soft model: 4e-3 in the activations "
        "at 0.1 N, 3e-5 at 1e-3 N).",
    )
    contact: bool = Field(
        default=False,
        description="Contact in the equilibrium (lip on lip, lips on the teeth): lips "
        "pressed together cannot pass into each other; slower per frame.",
    )
    jacobian: JacobianPolicy = Field(
        default=JacobianPolicy.REUSE,
        description="How often each frame's Jacobian gets fresh FEM sensitivities: 'reuse' "
        "(carried over up to 4 frames, refreshed early when a frame struggles; about 3x "
        "faster than 'exact' at the same marker error), 'once' (at each frame's start) or "
        "'exact' (at every accepted Levenberg-Marquardt step).",
    )
    burn_in_frames: int = Field(
        default=5, ge=0, le=1200, description="Frames solved before a shard's first frame."
    )
    shard_count: int | None = Field(
        default=None, ge=1, le=100_000, description="Shards to cut the takes into."
    )
    target_shard_seconds: float | None = Field(
        default=None,
        gt=0.0,
        le=86_400.0,
        allow_inf_nan=False,
        description="Largest estimated cost of one shard, seconds.",
    )
    output_dir: RequestPath | None = Field(
        default=None,
        description="Folder for exported results; must resolve inside the server's data "
        "roots (relative: to the first root).",
    )
    signal_path: RequestPath | None = Field(
        default=None,
        description="Forward jobs only (required there): the activation signal to "
        "simulate; must resolve inside the server's data roots.",
    )


class JobCreate(BaseModel):
    """A job submission. Give the model by ``model_id`` or by ``model_hash``, not both."""

    model_config = ConfigDict(extra="forbid")

    kind: JobKind = Field(default=JobKind.INVERSE, description="What the job does.")
    model_id: Id | None = Field(default=None, description="The face model's id.")
    model_hash: str | None = Field(
        default=None,
        pattern=r"^[0-9a-fA-F]{64}$",
        description="The face model's content hash (SHA-256, hex).",
    )
    capture_id: Id = Field(description="The capture whose takes to solve.")
    takes: Annotated[list[TakeName], Field(min_length=1, max_length=10_000)] | Literal["all"] = (
        Field(default="all", description="Names of the capture's takes to solve, or 'all'.")
    )
    options: JobOptions = Field(default_factory=JobOptions)

    @model_validator(mode="after")
    def _check(self) -> Self:
        if (self.model_id is None) == (self.model_hash is None):
            raise ValueError("give exactly one of model_id and model_hash")
        if self.kind is JobKind.FORWARD and self.options.signal_path is None:
            raise ValueError("a forward job needs options.signal_path")
        if self.kind is JobKind.INVERSE and self.options.signal_path is not None:
            raise ValueError("options.signal_path is for forward jobs only")
        return self


class TakePublic(BaseModel):
    """One take of a capture."""

    id: int
    name: str
    frame_count: int
    rate_hz: float = Field(description="Capture rate, frames per second.")
    marker_count: int


class ResidualPublic(BaseModel):
    """Marker RMS residual over a job's usable frames, millimetres."""

    count: int
    mean: float
    p50: float
    p90: float
    max: float


class JobSummaryPublic(BaseModel):
    """A job as listed: identity, state, frame counts."""

    id: int
    kind: str
    state: JobState
    model_id: int
    capture_id: int | None
    options: dict[str, Any]
    frames_total: int = Field(description="Frames to commit; 0 until the shards are planned.")
    frames_done: int = Field(description="Frames committed with a usable result.")
    frames_failed: int = Field(description="Frames committed as failed.")
    error: str | None = Field(description="Why it failed, crashed or was cancelled.")
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class JobPublic(JobSummaryPublic):
    """A job with its progress: ETA and residual statistics."""

    takes: list[TakePublic]
    frames_remaining: int
    fraction: float = Field(description="Share of frames committed (done or failed), 0 to 1.")
    frames_per_second: float | None = Field(description="Recent commit rate; null if unknown.")
    eta_seconds: float | None = Field(
        description="Seconds to go at that rate; 0 when nothing remains; null if unknown."
    )
    residual: ResidualPublic | None = Field(description="Null until a frame has a residual.")


class JobPagePublic(BaseModel):
    """One page of jobs, newest first."""

    items: list[JobSummaryPublic]
    next_cursor: int | None = Field(description="Pass as ?cursor= for the next page.")


class FramePublic(BaseModel):
    """The result of one frame's inverse solve."""

    take_id: int
    take: str = Field(description="The take's name.")
    frame: int = Field(description="Frame index within the take, 0-based.")
    status: FrameStatus
    marker_rms_mm: float | None
    marker_max_mm: float | None
    lm_iterations: int = Field(description="Levenberg-Marquardt iterations.")
    newton_iterations: int = Field(description="Newton iterations over all solves.")
    seconds: float = Field(description="Wall time of the frame's solve.")
    committed_at: datetime
    activations: list[float] | None = Field(
        default=None, description="Muscle activations in [0, 1] (with ?include=activations)."
    )
    jaw: list[float] | None = Field(
        default=None, description="Jaw parameters, 3 values (with ?include=jaw)."
    )


class FramePagePublic(BaseModel):
    """One page of a job's frame results, in (take, frame) order."""

    items: list[FramePublic]
    next_cursor: str | None = Field(description="Pass as ?cursor= for the next page.")


class CapturePublic(BaseModel):
    """An imported capture and its takes."""

    id: int
    name: str
    content_hash: str
    created_at: datetime
    takes: list[TakePublic]


class CapturePagePublic(BaseModel):
    """One page of captures, oldest first."""

    items: list[CapturePublic]
    next_cursor: int | None


class ModelPublic(BaseModel):
    """A simulation-ready face model."""

    id: int
    name: str
    content_hash: str
    node_count: int
    element_count: int
    muscle_count: int
    marker_count: int
    created_at: datetime


class ModelPagePublic(BaseModel):
    """One page of face models, oldest first."""

    items: list[ModelPublic]
    next_cursor: int | None


class MigrationPublic(BaseModel):
    """Where the database schema is."""

    current: str | None
    head: str


class HealthPublic(BaseModel):
    """Whether the service can do its work."""

    status: Literal["ok", "unavailable"]
    database: Literal["ok", "unreachable"]
    migration: MigrationPublic | None = Field(description="Null when the database is unreachable.")
    message: str | None = Field(default=None, description="What is wrong, when not ok.")


class PhoneStatisticsPublic(BaseModel):
    """How many physemes a set has for one phone, and how long and good they are."""

    phone: str = Field(description="Festival phone code (pau: silence).")
    count: int
    mean_duration_s: float = Field(description="Mean body duration, seconds.")
    mean_quality: float = Field(description="Mean quality in [0, 1] (1: a perfect fit).")


class PhysemeSetPublic(BaseModel):
    """A version of the physeme store."""

    id: int
    version: int
    state: str = Field(description="building, validated, current, failed or retired.")
    source: str = Field(description="Where its takes came from.")
    source_job_ids: list[int]
    record_count: int = Field(description="Physemes in the set.")
    take_count: int
    phone_count: int = Field(description="Distinct phones.")
    created_at: datetime
    switched_at: datetime | None = Field(description="When it last became current.")


class PhysemeStorePublic(BaseModel):
    """A set with its per-phone statistics (by default the current one)."""

    set: PhysemeSetPublic
    phones: list[PhoneStatisticsPublic]


class PhysemeSetListPublic(BaseModel):
    """Every set, newest version first."""

    items: list[PhysemeSetPublic]
