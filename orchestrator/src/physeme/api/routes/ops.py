"""Operations routes, public (no token): ``/healthz`` and ``/metrics``."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import Engine, text
from sqlalchemy.exc import SQLAlchemyError

from physeme.api.metrics import Metrics
from physeme.api.schemas import HealthPublic, MigrationPublic
from physeme.store import current_revision, head_revision

router = APIRouter(tags=["operations"])


def check_health(engine: Engine) -> HealthPublic:
    """Whether the database answers and its schema is at this code's migration head."""
    head = head_revision()
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        current = current_revision(engine)
    except (SQLAlchemyError, OSError) as error:
        return HealthPublic(
            status="unavailable",
            database="unreachable",
            migration=None,
            message=f"database unreachable: {type(error).__name__}",
        )
    migration = MigrationPublic(current=current, head=head)
    if current != head:
        return HealthPublic(
            status="unavailable",
            database="ok",
            migration=migration,
            message=f"database at revision {current}, expected {head}: run `physeme serve` "
            "(it migrates at start-up)",
        )
    return HealthPublic(status="ok", database="ok", migration=migration)


@router.get(
    "/healthz",
    response_model=HealthPublic,
    summary="Health: database reachable, schema at head",
    responses={503: {"model": HealthPublic, "description": "Not ready."}},
)
def healthz(request: Request) -> JSONResponse:
    """200 when the database answers and is migrated to head, else 503."""
    health = check_health(request.app.state.engine)
    return JSONResponse(
        health.model_dump(mode="json"), status_code=200 if health.status == "ok" else 503
    )


@router.get(
    "/metrics",
    response_model=None,
    response_class=Response,
    summary="Prometheus metrics",
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text."}},
)
def metrics(request: Request) -> Response:
    """Request counts and latencies by route and status; jobs by state; frames committed."""
    registry: Metrics = request.app.state.metrics
    return Response(generate_latest(registry.registry), media_type=CONTENT_TYPE_LATEST)
