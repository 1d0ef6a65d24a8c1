"""``/v1/captures`` and ``/v1/models``: what jobs can refer to."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from physeme.api.deps import ReadSessionDep, authenticated
from physeme.api.queries import capture_page, model_page
from physeme.api.schemas import (
    MAX_ID,
    MAX_PAGE_LIMIT,
    CapturePagePublic,
    CapturePublic,
    ErrorBody,
    ModelPagePublic,
    ModelPublic,
    TakePublic,
)

router = APIRouter(prefix="/v1", tags=["catalog"], dependencies=[authenticated])

_errors: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "No, a bad or a revoked API token."},
    422: {"model": ErrorBody, "description": "Invalid request."},
    503: {"model": ErrorBody, "description": "The database is unavailable."},
}

CursorQuery = Annotated[
    int | None, Query(ge=1, le=MAX_ID, description="next_cursor of the previous page.")
]
LimitQuery = Annotated[int, Query(ge=1, le=MAX_PAGE_LIMIT, description="Items per page.")]


@router.get(
    "/captures", response_model=CapturePagePublic, summary="List captures", responses=_errors
)
def list_captures(
    session: ReadSessionDep, cursor: CursorQuery = None, limit: LimitQuery = 50
) -> CapturePagePublic:
    """Imported captures with their takes, oldest first."""
    rows, next_cursor = capture_page(session, limit=limit, cursor=cursor)
    return CapturePagePublic(
        items=[
            CapturePublic(
                id=c.id,
                name=c.name,
                content_hash=c.content_hash,
                created_at=c.created_at,
                takes=[
                    TakePublic(
                        id=t.id,
                        name=t.name,
                        frame_count=t.frame_count,
                        rate_hz=t.rate_hz,
                        marker_count=t.marker_count,
                    )
                    for t in c.takes
                ],
            )
            for c in rows
        ],
        next_cursor=next_cursor,
    )


@router.get(
    "/models", response_model=ModelPagePublic, summary="List face models", responses=_errors
)
def list_models(
    session: ReadSessionDep, cursor: CursorQuery = None, limit: LimitQuery = 50
) -> ModelPagePublic:
    """Simulation-ready face models, oldest first."""
    rows, next_cursor = model_page(session, limit=limit, cursor=cursor)
    return ModelPagePublic(
        items=[
            ModelPublic(
                id=m.id,
                name=m.name,
                content_hash=m.content_hash,
                node_count=m.node_count,
                element_count=m.element_count,
                muscle_count=m.muscle_count,
                marker_count=m.marker_count,
                created_at=m.created_at,
            )
            for m in rows
        ],
        next_cursor=next_cursor,
    )
