"""The dashboard's routes: the page, a job's live event stream, shards, sequences, curves.

Everything under ``/v1/dashboard`` needs a bearer token (viewer or above), like the
rest of ``/v1``; the page itself (``/ui/``, static files) is public and asks for a token,
which it keeps in the tab's ``sessionStorage`` and sends as ``Authorization: Bearer``.

**Live stream.** ``GET /v1/dashboard/jobs/{id}/events`` answers ``text/event-stream``
(server-sent events). Every event is ``event: snapshot`` with a
:class:`~physeme.web.schemas.JobLivePublic` as ``data``: one at once, then one whenever
the job's state, frame counts or shards change (looked at every
``PHYSEME_WEB_STREAM_POLL_S``); a ``: keep-alive`` comment fills silences; when the
job is terminal the last snapshot is followed by ``event: end`` and the stream closes.
The page reads it with ``fetch`` (so the token travels in a header, not in the URL, as
``EventSource`` would need).

The stream is left out of the OpenAPI document (a running job's stream does not end);
``GET /v1/dashboard/jobs/{id}`` is the same snapshot, once.

**Viewer.** Skin sequences (:mod:`physeme.web.sequence`) are found under
``PHYSEME_WEB_SEQUENCE_ROOTS`` (folders with a ``sequence.json``, up to two levels
down): ``GET /v1/dashboard/sequences`` lists them by id (``<root index>/<folder>``),
``GET /v1/dashboard/sequence?id=...`` gives one's manifest and the URLs of its three
raw arrays, served as ``application/octet-stream`` by
``GET /v1/dashboard/sequence/files/{file}?id=...``. An id is looked up among the
folders found, never joined onto a path.

**Physeme store.** The page lists phones with ``GET /v1/physemes`` (not part of this
router; a 404 there hides the table); ``GET /v1/dashboard/physemes/{phone}/curves``
gives the activation curves of one phone's physemes in the current set.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import (
    FileResponse,
    JSONResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

from physeme.api.deps import AppState, JobId, ReadSessionDep, StateDep, authenticated
from physeme.api.errors import ApiError
from physeme.api.routes.jobs import job_public
from physeme.api.schemas import ErrorBody
from physeme.jobs.states import ShardState, utc_now
from physeme.store import NotFoundError, Shard, Take, get_job
from physeme.store.physemes import current_set, list_records
from physeme.web import sequence as seq
from physeme.web.schemas import (
    JobLivePublic,
    PhonePublic,
    PhysemeCurvePublic,
    PhysemeCurvesPublic,
    SequencePagePublic,
    SequencePublic,
    SequenceSummaryPublic,
    ShardPublic,
    WorkerPublic,
)
from physeme.web.settings import WebSettings

#: The built page (index.html, dashboard.js, style.css), written by ``npm run build`` in
#: ``orchestrator/web``; not in git.
STATIC_DIR = Path(__file__).resolve().parent / "static" / "dist"
#: Where ``/ui`` is mounted.
UI_PATH = "/ui"

_errors: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "No, a bad or a revoked API token."},
    404: {"model": ErrorBody, "description": "No such job, sequence or phone."},
    422: {"model": ErrorBody, "description": "Invalid request."},
    503: {"model": ErrorBody, "description": "The database is unavailable."},
}

api_router = APIRouter(prefix="/v1/dashboard", tags=["dashboard"], dependencies=[authenticated])
page_router = APIRouter(include_in_schema=False)


def web_settings(request: Request) -> WebSettings:
    """The app's :class:`WebSettings`, read from the environment at first use."""
    settings = getattr(request.app.state, "physeme_web", None)
    if settings is None:
        settings = WebSettings()
        request.app.state.physeme_web = settings
    assert isinstance(settings, WebSettings)
    return settings


class PageFiles(StaticFiles):
    """The built page; while it is not built, every request gets a 503 that says how."""

    async def check_config(self) -> None:
        if STATIC_DIR.is_dir():
            await super().check_config()

    async def get_response(self, path: str, scope: Scope) -> Response:
        if not (STATIC_DIR / "index.html").is_file():
            return JSONResponse(
                {
                    "error": {
                        "code": "unavailable",
                        "message": f"the dashboard is not built ({STATIC_DIR} has no "
                        "index.html): run `npm ci && npm run build` in orchestrator/web "
                        "(deploy/setup.sh does)",
                        "details": None,
                    }
                },
                status_code=503,
            )
        return await super().get_response(path, scope)


def static_files() -> StaticFiles:
    """The page's static files, to mount at :data:`UI_PATH` (``html=True``: / → index)."""
    return PageFiles(directory=STATIC_DIR, html=True, check_dir=False)


@page_router.get("/")
def root() -> RedirectResponse:
    """The service's root opens the dashboard."""
    return RedirectResponse(f"{UI_PATH}/", status_code=307)


# --- jobs: snapshot and live stream ------------------------------------------------


def _shards(session: Session, job_id: int) -> list[ShardPublic]:
    rows = session.execute(
        select(Shard, Take.name)
        .join(Take, Take.id == Shard.take_id)
        .where(Shard.job_id == job_id)
        .order_by(Shard.position)
    )
    shards = []
    for shard, take in rows:
        committed = (
            0
            if shard.last_committed_frame is None
            else max(0, shard.last_committed_frame - shard.commit_start + 1)
        )
        shards.append(
            ShardPublic(
                id=shard.id,
                position=shard.position,
                take_id=shard.take_id,
                take=str(take),
                solve_start=shard.solve_start,
                commit_start=shard.commit_start,
                end=shard.end,
                state=ShardState(shard.state),
                attempts=shard.attempts,
                frames_committed=committed,
                worker_id=shard.worker_id,
                heartbeat_at=shard.heartbeat_at,
                error=shard.error,
            )
        )
    return shards


def worker_health(
    shards: list[ShardPublic], *, now: datetime, stale_s: float
) -> list[WorkerPublic]:
    """Per worker (shard claimer): running and finished shards, heartbeat age, status.

    A worker is ``healthy`` when every shard it runs heartbeated within ``stale_s``,
    ``stale`` when one has not, ``idle`` when it runs none. Failed attempts count its
    shards that were retried after it (attempts > 1) or failed.
    """
    by_worker: dict[str, list[ShardPublic]] = {}
    for shard in shards:
        if shard.worker_id:
            by_worker.setdefault(shard.worker_id, []).append(shard)
    workers = []
    for worker_id, held in sorted(by_worker.items()):
        running = [s for s in held if s.state is ShardState.RUNNING]
        beats = [s.heartbeat_at for s in held if s.heartbeat_at is not None]
        last = max(beats) if beats else None
        running_beats = [s.heartbeat_at for s in running if s.heartbeat_at is not None]
        oldest_running = min(running_beats) if running_beats else None
        status: Literal["healthy", "stale", "idle"]
        if not running:
            status = "idle"
        elif oldest_running is None or (now - oldest_running).total_seconds() > stale_s:
            status = "stale"
        else:
            status = "healthy"
        workers.append(
            WorkerPublic(
                worker_id=worker_id,
                status=status,
                running_shards=len(running),
                finished_shards=sum(s.state is ShardState.COMPLETED for s in held),
                failed_attempts=sum(
                    s.state is ShardState.FAILED or (s.attempts > 1 and s.error is not None)
                    for s in held
                ),
                last_heartbeat_at=last,
                heartbeat_age_s=None if last is None else max(0.0, (now - last).total_seconds()),
            )
        )
    return workers


def live_snapshot(
    session: Session, state: AppState, job_id: int, settings: WebSettings
) -> JobLivePublic:
    """The job, its shards and its workers now (the job's progress through the cache)."""
    try:
        job = get_job(session, job_id)
    except NotFoundError as error:
        raise ApiError(404, "not_found", str(error)) from None
    now = utc_now()
    shards = _shards(session, job_id)
    return JobLivePublic(
        job=job_public(session, job, state.progress.get(session, job)),
        shards=shards,
        workers=worker_health(shards, now=now, stale_s=settings.worker_stale_s),
        at=now,
    )


@api_router.get(
    "/jobs/{job_id}",
    response_model=JobLivePublic,
    summary="A job with its shards and workers",
    responses=_errors,
)
def job_snapshot(
    job_id: JobId, session: ReadSessionDep, state: StateDep, request: Request
) -> JobLivePublic:
    """One snapshot of what the live stream sends."""
    return live_snapshot(session, state, job_id, web_settings(request))


def _event(name: str, data: str, event_id: str | None = None) -> bytes:
    lines = [f"event: {name}"]
    if event_id is not None:
        lines.append(f"id: {event_id}")
    lines.extend(f"data: {line}" for line in data.splitlines() or [""])
    return ("\n".join(lines) + "\n\n").encode()


def _fingerprint(snapshot: JobLivePublic) -> str:
    """What changes when the page has something new to show (not the clock)."""
    job = snapshot.job
    shards = [(s.id, s.state, s.attempts, s.frames_committed, s.worker_id) for s in snapshot.shards]
    # Heartbeat ages in 5 s steps: a silent worker's age still moves on the page.
    workers = [
        (w.worker_id, w.status, None if w.heartbeat_age_s is None else int(w.heartbeat_age_s // 5))
        for w in snapshot.workers
    ]
    return json.dumps(
        [job.state, job.frames_total, job.frames_done, job.frames_failed, shards, workers],
        default=str,
    )


def _read_snapshot(state: AppState, job_id: int, settings: WebSettings) -> JobLivePublic:
    with state.read_sessions.begin() as session:
        return live_snapshot(session, state, job_id, settings)


async def _stream(
    request: Request, state: AppState, job_id: int, first: JobLivePublic, settings: WebSettings
) -> AsyncIterator[bytes]:
    snapshot = first
    sent = ""
    serial = 0
    last_write = time.monotonic()
    ends_at = last_write + settings.stream_max_s
    yield f"retry: {int(settings.stream_poll_s * 1000)}\n\n".encode()
    while True:
        mark = _fingerprint(snapshot)
        if mark != sent:
            serial += 1
            yield _event("snapshot", snapshot.model_dump_json(), str(serial))
            sent, last_write = mark, time.monotonic()
        if snapshot.job.state.is_terminal():
            yield _event("end", json.dumps({"state": str(snapshot.job.state)}))
            return
        if time.monotonic() >= ends_at:
            return
        await asyncio.sleep(settings.stream_poll_s)
        if await request.is_disconnected():
            return
        if time.monotonic() - last_write >= settings.stream_keepalive_s:
            yield b": keep-alive\n\n"
            last_write = time.monotonic()
        try:
            snapshot = await run_in_threadpool(_read_snapshot, state, job_id, settings)
        except ApiError:
            return  # the job was deleted meanwhile


# Not in the OpenAPI document: a stream of a running job does not end, which no
# generic client (nor the schema fuzzer) can use; the module docs describe it.
@api_router.get("/jobs/{job_id}/events", response_class=StreamingResponse, include_in_schema=False)
async def job_events(job_id: JobId, state: StateDep, request: Request) -> StreamingResponse:
    """Server-sent events: a snapshot now, then on every change, ``end`` when terminal."""
    settings = web_settings(request)
    # Read once before answering, so an unknown job is a plain 404, not an empty stream.
    first = await run_in_threadpool(_read_snapshot, state, job_id, settings)
    return StreamingResponse(
        _stream(request, state, job_id, first, settings),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )


# --- the viewer's sequences ----------------------------------------------------------


def _sequence_dirs(settings: WebSettings) -> tuple[dict[str, Path], list[str]]:
    """``{id: folder}`` of every folder with a sequence.json, up to two levels deep."""
    found: dict[str, Path] = {}
    problems: list[str] = []
    for index, root in enumerate(settings.sequence_roots):
        if not root.is_dir():
            continue
        for manifest in sorted(
            [*root.glob(f"*/{seq.MANIFEST}"), *root.glob(f"*/*/{seq.MANIFEST}")]
        ):
            folder = manifest.parent
            relative = folder.relative_to(root)
            if not all(seq.NAME_PATTERN.match(part) for part in relative.parts):
                problems.append(f"{folder}: folder names may use letters, digits, . _ - only")
                continue
            found[f"{index}/{relative.as_posix()}"] = folder
    return found, problems


def _summary(sequence_id: str, manifest: seq.SequenceManifest) -> dict[str, Any]:
    return {
        "id": sequence_id,
        "name": manifest.name,
        "frame_count": manifest.frame_count,
        "rate_hz": manifest.rate_hz,
        "duration_s": manifest.duration_s,
        "vertex_count": manifest.vertex_count,
        "triangle_count": manifest.triangle_count,
        "muscle_count": len(manifest.muscles),
        "source": manifest.source,
    }


def _find_sequence(settings: WebSettings, sequence_id: str) -> seq.SequenceManifest:
    folders, _ = _sequence_dirs(settings)
    folder = folders.get(sequence_id)
    if folder is None:
        raise ApiError(404, "not_found", f"no skin sequence {sequence_id!r}")
    try:
        return seq.read_manifest(folder)
    except seq.SequenceError as error:
        raise ApiError(422, "invalid_sequence", str(error)) from None


SequenceId = Annotated[
    str,
    Query(
        min_length=3,
        max_length=400,
        pattern=r"^[0-9]{1,3}/[A-Za-z0-9][A-Za-z0-9._/-]*$",
        description="The sequence's id, from the listing.",
    ),
]


@api_router.get(
    "/sequences",
    response_model=SequencePagePublic,
    summary="Skin sequences the viewer can play",
    responses=_errors,
)
def list_sequences(request: Request) -> SequencePagePublic:
    """Every readable sequence under PHYSEME_WEB_SEQUENCE_ROOTS, and the unreadable ones."""
    folders, problems = _sequence_dirs(web_settings(request))
    items = []
    for sequence_id, folder in folders.items():
        try:
            items.append(SequenceSummaryPublic(**_summary(sequence_id, seq.read_manifest(folder))))
        except seq.SequenceError as error:
            problems.append(str(error))
    return SequencePagePublic(items=items, problems=problems)


@api_router.get(
    "/sequence", response_model=SequencePublic, summary="A skin sequence", responses=_errors
)
def get_sequence(request: Request, id: SequenceId) -> SequencePublic:
    """A sequence's manifest and the URLs of its arrays."""
    manifest = _find_sequence(web_settings(request), id)
    base = str(request.url_for("sequence_file", name="_")).removesuffix("/_")
    return SequencePublic(
        **_summary(id, manifest),
        muscles=list(manifest.muscles),
        phones=[
            PhonePublic(label=p.label, start_s=p.start_s, end_s=p.end_s) for p in manifest.phones
        ],
        up=list(manifest.up),
        front=list(manifest.front),
        files={
            key: f"{base}/{name}?id={id}"
            for key, name in (
                ("triangles", seq.TRIANGLES),
                ("positions", seq.POSITIONS),
                ("activations", seq.ACTIVATIONS),
            )
        },
    )


@api_router.get(
    "/sequence/files/{name}",
    name="sequence_file",
    response_class=FileResponse,
    summary="One raw array of a skin sequence",
    responses={**_errors, 200: {"content": {"application/octet-stream": {}}}},
)
def sequence_file(request: Request, name: str, id: SequenceId) -> FileResponse:
    """triangles.u32, positions.f32 or activations.f32, little-endian, as written."""
    if name not in seq.ARRAY_FILES:
        raise ApiError(
            404,
            "not_found",
            f"a sequence has no file {name!r}; it has {', '.join(seq.ARRAY_FILES)}",
        )
    manifest = _find_sequence(web_settings(request), id)
    return FileResponse(
        manifest.path / name,
        media_type="application/octet-stream",
        headers={"Cache-Control": "private, max-age=60"},
    )


# --- physeme store: activation curves of one phone ----------------------------------


@api_router.get(
    "/physemes/{label}/curves",
    response_model=PhysemeCurvesPublic,
    summary="Activation curves of one phone's physemes (current set)",
    responses=_errors,
)
def physeme_curves(
    session: ReadSessionDep,
    label: Annotated[
        str,
        PathParam(min_length=1, max_length=8, pattern=r"^[A-Za-z0-9_#@-]+$", description="Phone."),
    ],
    limit: Annotated[int, Query(ge=1, le=50, description="Physemes to return.")] = 8,
) -> PhysemeCurvesPublic:
    """The first ``limit`` physemes of phone ``label`` in the current set, with their curves."""
    current = current_set(session)
    if current is None:
        raise ApiError(404, "not_found", "there is no current physeme set (run physemes rebuild)")
    records = list_records(session, current.id, label)
    if not records:
        raise ApiError(404, "not_found", f"the current set has no physeme of phone {label!r}")
    return PhysemeCurvesPublic(
        set_version=current.version,
        label=label,
        count=len(records),
        items=[
            PhysemeCurvePublic(
                position=r.position,
                take=r.take,
                left_label=r.left_label,
                right_label=r.right_label,
                rate_hz=r.rate_hz,
                quality=r.quality,
                activations=[[round(float(v), 5) for v in row] for row in r.array("activations")],
            )
            for r in records[:limit]
        ],
    )
