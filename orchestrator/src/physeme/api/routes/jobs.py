"""``/v1/jobs``: submit, list, inspect and cancel jobs; a job's frame results.

Idempotent submission: ``POST /v1/jobs`` needs an ``Idempotency-Key`` header. The first
submission under a key creates the job and answers **202 Accepted**; a repeat of the same
submission (the same kind, model, capture, takes and options after resolving names and
filling in option defaults) answers **200 OK** with the same job, so a client can retry
blindly; both carry ``Location: /v1/jobs/{id}`` and ``Idempotent-Replayed: false|true``.
The same key with a different submission is **409** ``idempotency_conflict``.

Cancelling: a pending, running or crashed job goes to ``cancelled`` (through the guarded
state transition) and its unfinished shards are cancelled; a job already completed,
failed or cancelled answers **409** ``job_terminal``. Any submitter may cancel any job:
jobs record no owner.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Query, Response, status
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from sqlalchemy.orm.exc import StaleDataError

from physeme.api.deps import (
    JobId,
    ReadSessionDep,
    SessionDep,
    StateDep,
    SubmitterDep,
    authenticated,
)
from physeme.api.errors import ApiError, PathOutsideRootsError
from physeme.api.paths import resolve_in_roots
from physeme.api.queries import (
    FrameCursor,
    capture_takes,
    frame_counts,
    frame_page,
    model_by_hash,
    takes_by_name,
)
from physeme.api.schemas import (
    IDEMPOTENCY_KEY_MAX,
    IDEMPOTENCY_KEY_PATTERN,
    MAX_FRAME_PAGE_LIMIT,
    MAX_ID,
    MAX_PAGE_LIMIT,
    ErrorBody,
    FramePagePublic,
    FramePublic,
    JobCreate,
    JobKind,
    JobPagePublic,
    JobPublic,
    JobSummaryPublic,
    ResidualPublic,
    TakeName,
    TakePublic,
)
from physeme.jobs import InvalidTransitionError, JobState, transition
from physeme.jobs.states import FrameStatus
from physeme.store import (
    IdempotencyConflictError,
    Job,
    JobFilter,
    JobProgress,
    NotFoundError,
    StoreError,
    Take,
    cancel_shards,
    create_job,
    get_capture,
    get_job,
    get_model,
    job_progress,
    list_jobs,
)

_Responses = dict[int | str, dict[str, Any]]


def _error(description: str) -> dict[str, Any]:
    return {"model": ErrorBody, "description": description}


_READ: _Responses = {
    401: _error("No, a bad or a revoked API token."),
    422: _error("Invalid request."),
    503: _error("The database is unavailable."),
}
_ONE_JOB: _Responses = {**_READ, 404: _error("No such job.")}
_WRITE: _Responses = {**_READ, 403: _error("The token's role does not allow this.")}

_SUBMIT_HEADERS: dict[str, Any] = {
    "Location": {"description": "/v1/jobs/{id} of the job.", "schema": {"type": "string"}},
    "Idempotent-Replayed": {
        "description": "true when an earlier submission was replayed.",
        "schema": {"type": "string", "enum": ["true", "false"]},
    },
}

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[authenticated])


def _take_public(take: Take) -> TakePublic:
    return TakePublic(
        id=take.id,
        name=take.name,
        frame_count=take.frame_count,
        rate_hz=take.rate_hz,
        marker_count=take.marker_count,
    )


def _summary_fields(job: Job, done: int, failed: int) -> dict[str, Any]:
    return {
        "id": job.id,
        "kind": job.kind,
        "state": JobState(job.state),
        "model_id": job.model_id,
        "capture_id": job.capture_id,
        "options": dict(job.options or {}),
        "frames_total": job.frames_total,
        "frames_done": done,
        "frames_failed": failed,
        "error": job.error,
        "created_at": job.created_at,
        "updated_at": job.updated_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
    }


def job_public(session: Session, job: Job, progress: JobProgress | None = None) -> JobPublic:
    """A job with its progress (frame counts, rate, ETA, residual statistics).

    Args:
        progress: The job's progress if the caller has it (default: computed now).
    """
    progress = progress if progress is not None else job_progress(session, job.id)
    residual = progress.residual
    return JobPublic(
        **_summary_fields(job, progress.frames_done, progress.frames_failed),
        takes=[_take_public(t) for t in job.takes],
        frames_remaining=progress.frames_remaining,
        fraction=progress.fraction,
        frames_per_second=progress.frames_per_second,
        eta_seconds=progress.eta_seconds,
        residual=None
        if residual is None
        else ResidualPublic(
            count=residual.count,
            mean=residual.mean,
            p50=residual.p50,
            p90=residual.p90,
            max=residual.max,
        ),
    )


def _found(session: Session, job_id: int, *, for_update: bool = False) -> Job:
    try:
        return get_job(session, job_id, for_update=for_update)
    except NotFoundError as error:
        raise ApiError(404, "not_found", str(error)) from None


def _resolve_submission(
    session: Session, body: JobCreate, state: StateDep
) -> tuple[int, list[int], dict[str, Any]]:
    """The model id, take ids and stored options of a submission (422 on a bad reference)."""
    try:
        if body.model_id is not None:
            model_id = get_model(session, body.model_id).id
        else:
            assert body.model_hash is not None
            model = model_by_hash(session, body.model_hash.lower())
            if model is None:
                raise NotFoundError(f"no model with content hash {body.model_hash.lower()}")
            model_id = model.id
        get_capture(session, body.capture_id)
    except NotFoundError as error:
        raise ApiError(422, "unknown_reference", str(error)) from None
    if body.takes == "all":
        takes = capture_takes(session, body.capture_id)
        if not takes:
            raise ApiError(422, "unknown_reference", f"capture {body.capture_id} has no takes")
    else:
        names = list(dict.fromkeys(body.takes))
        takes = takes_by_name(session, body.capture_id, names)
        missing = sorted(set(names) - {t.name for t in takes})
        if missing:
            shown = ", ".join(repr(n) for n in missing[:5])
            raise ApiError(
                422,
                "unknown_reference",
                f"capture {body.capture_id} has no take(s) named {shown}",
            )
    options = body.options.model_dump(mode="json", exclude_none=True)
    for field in ("output_dir", "signal_path"):
        if field in options:
            try:
                options[field] = str(resolve_in_roots(options[field], state.settings.data_roots))
            except PathOutsideRootsError as error:
                raise ApiError(
                    422, "path_outside_data_roots", f"options.{field}: {error}"
                ) from None
    return model_id, [t.id for t in takes], options


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobPublic,
    summary="Submit a job (idempotent)",
    responses={
        200: {
            "model": JobPublic,
            "description": "A repeat of an earlier submission: the same job.",
            "headers": _SUBMIT_HEADERS,
        },
        202: {"description": "The job was created.", "headers": _SUBMIT_HEADERS},
        **_WRITE,
        409: _error("The key was used for another submission."),
        413: _error("The body is too large."),
    },
)
def submit_job(
    body: JobCreate,
    response: Response,
    session: SessionDep,
    state: StateDep,
    caller: SubmitterDep,
    idempotency_key: Annotated[
        str,
        Header(
            alias="Idempotency-Key",
            min_length=1,
            max_length=IDEMPOTENCY_KEY_MAX,
            pattern=IDEMPOTENCY_KEY_PATTERN,
            description="Chosen by the client, unique per intended job; a retry reuses it.",
        ),
    ],
) -> JobPublic:
    """Submits a job; see the module docs for the idempotency rules."""
    model_id, take_ids, options = _resolve_submission(session, body, state)
    try:
        job, created = create_job(
            session,
            idempotency_key=idempotency_key,
            kind=body.kind.value,
            model_id=model_id,
            take_ids=take_ids,
            capture_id=body.capture_id,
            options=options,
        )
    except IdempotencyConflictError as error:
        raise ApiError(409, "idempotency_conflict", str(error)) from None
    except NotFoundError as error:
        raise ApiError(422, "unknown_reference", str(error)) from None
    except (StoreError, ValueError) as error:
        raise ApiError(422, "invalid_request", str(error)) from None
    except IntegrityError:
        raise ApiError(
            409, "conflict", "the submission clashed with a concurrent change; retry it"
        ) from None
    response.status_code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    response.headers["Idempotent-Replayed"] = "false" if created else "true"
    return job_public(session, job)


@router.get("", response_model=JobPagePublic, summary="List jobs", responses=_READ)
def list_jobs_route(
    session: ReadSessionDep,
    state: Annotated[
        list[JobState] | None, Query(description="Only jobs in these states (repeatable).")
    ] = None,
    kind: Annotated[JobKind | None, Query(description="Only jobs of this kind.")] = None,
    model_id: Annotated[
        int | None, Query(ge=1, le=MAX_ID, description="Only jobs of this face model.")
    ] = None,
    cursor: Annotated[
        int | None, Query(ge=1, le=MAX_ID, description="next_cursor of the previous page.")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE_LIMIT, description="Jobs per page.")] = 50,
) -> JobPagePublic:
    """Lists jobs newest first, a page at a time."""
    where = JobFilter(
        states=tuple(state or ()), kind=kind.value if kind else None, model_id=model_id
    )
    page = list_jobs(session, where, limit=limit, cursor=cursor)
    counts = frame_counts(session, [j.id for j in page.items])
    return JobPagePublic(
        items=[
            JobSummaryPublic(**_summary_fields(j, *counts.get(j.id, (0, 0)))) for j in page.items
        ],
        next_cursor=page.next_cursor,
    )


@router.get(
    "/{job_id}", response_model=JobPublic, summary="A job and its progress", responses=_ONE_JOB
)
def get_job_route(job_id: JobId, session: ReadSessionDep, state: StateDep) -> JobPublic:
    """A job: state, frames done/failed/total, rate, ETA and residual statistics.

    The frame counts, residuals and ETA may be up to ``PHYSEME_API_PROGRESS_CACHE_S``
    (default 1 s) old; the state is always current.
    """
    job = _found(session, job_id)
    return job_public(session, job, state.progress.get(session, job))


@router.get(
    "/{job_id}/frames",
    response_model=FramePagePublic,
    summary="A job's per-frame results",
    responses=_ONE_JOB,
)
def list_frames(
    job_id: JobId,
    session: ReadSessionDep,
    cursor: Annotated[
        str | None,
        Query(
            pattern=r"^[0-9]{1,10}:[0-9]{1,10}$",
            description="next_cursor of the previous page ('<take_id>:<frame>').",
        ),
    ] = None,
    limit: Annotated[
        int, Query(ge=1, le=MAX_FRAME_PAGE_LIMIT, description="Frames per page.")
    ] = 100,
    take: Annotated[TakeName | None, Query(description="Only the take of this name.")] = None,
    status_: Annotated[
        FrameStatus | None, Query(alias="status", description="Only frames with this status.")
    ] = None,
    include: Annotated[
        list[Literal["activations", "jaw"]] | None,
        Query(description="Arrays to include (repeatable): activations, jaw."),
    ] = None,
) -> FramePagePublic:
    """A job's frame results in (take, frame) order: residuals, iterations, time."""
    _found(session, job_id)
    try:
        parsed = FrameCursor.parse(cursor) if cursor is not None else None
    except ValueError as error:
        raise ApiError(422, "invalid_request", f"cursor: {error}") from None
    page = frame_page(session, job_id, limit=limit, cursor=parsed, take=take, status=status_)
    wanted = set(include or ())
    items = [
        FramePublic(
            take_id=row.take_id,
            take=name,
            frame=row.frame,
            status=FrameStatus(row.status),
            marker_rms_mm=row.marker_rms_mm,
            marker_max_mm=row.marker_max_mm,
            lm_iterations=row.lm_iterations,
            newton_iterations=row.newton_iterations,
            seconds=row.seconds,
            committed_at=row.committed_at,
            activations=row.activations_array().tolist() if "activations" in wanted else None,
            jaw=row.jaw_array().tolist() if "jaw" in wanted else None,
        )
        for row, name in page.rows
    ]
    return FramePagePublic(
        items=items, next_cursor=str(page.next_cursor) if page.next_cursor else None
    )


@router.post(
    "/{job_id}/cancel",
    response_model=JobPublic,
    summary="Cancel a job",
    responses={**_WRITE, **_ONE_JOB, 409: _error("The job is already finished.")},
)
def cancel_job(job_id: JobId, session: SessionDep, caller: SubmitterDep) -> JobPublic:
    """Cancels a pending, running or crashed job and its unfinished shards.

    Any submitter (or admin) may cancel any job: jobs record no owner.
    """
    job = _found(session, job_id, for_update=True)
    current = JobState(job.state)
    if current.is_terminal():
        raise ApiError(
            409,
            "job_terminal",
            f"job {job.id} is already {current}; only pending, running or crashed jobs "
            "can be cancelled",
        )
    try:
        transition(job, JobState.CANCELLED, reason=f"cancelled by {caller.name!r}")
        cancel_shards(session, job.id, reason="job cancelled")
        session.flush()
    except InvalidTransitionError as error:
        raise ApiError(409, "job_terminal", str(error)) from None
    except StaleDataError:
        raise ApiError(
            409, "conflict", f"job {job_id} changed while it was being cancelled; retry"
        ) from None
    return job_public(session, job)
