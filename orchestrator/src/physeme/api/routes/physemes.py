"""``/v1/physemes``: the physeme store — the current set, per-phone statistics, versions.

Reads only; a nightly rebuild may switch the current set at any moment, and each
request reads one consistent snapshot (the set and its statistics in one session).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from sqlalchemy.orm import Session

from physeme.api.deps import ReadSessionDep, authenticated
from physeme.api.errors import ApiError
from physeme.api.schemas import (
    ErrorBody,
    PhoneStatisticsPublic,
    PhysemeSetListPublic,
    PhysemeSetPublic,
    PhysemeStorePublic,
)
from physeme.store.errors import NotFoundError
from physeme.store.models import PhysemeSet
from physeme.store.physemes import current_set, get_set_by_version, list_sets, phone_statistics

router = APIRouter(prefix="/v1", tags=["physemes"], dependencies=[authenticated])

_errors: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "No, a bad or a revoked API token."},
    404: {"model": ErrorBody, "description": "No such set (or no current set yet)."},
    422: {"model": ErrorBody, "description": "Invalid request."},
    503: {"model": ErrorBody, "description": "The database is unavailable."},
}


def _public(physeme_set: PhysemeSet) -> PhysemeSetPublic:
    return PhysemeSetPublic(
        id=physeme_set.id,
        version=physeme_set.version,
        state=str(physeme_set.state),
        source=physeme_set.source,
        source_job_ids=list(physeme_set.source_job_ids),
        record_count=physeme_set.record_count,
        take_count=physeme_set.take_count,
        phone_count=physeme_set.phone_count,
        created_at=physeme_set.created_at,
        switched_at=physeme_set.switched_at,
    )


def _chosen(session: Session, version: int | None) -> PhysemeSet:
    if version is not None:
        try:
            return get_set_by_version(session, version)
        except NotFoundError as error:
            raise ApiError(404, "not_found", str(error)) from None
    found = current_set(session)
    if found is None:
        raise ApiError(404, "not_found", "no physeme set is current yet (run the rebuild)")
    return found


@router.get(
    "/physemes",
    response_model=PhysemeStorePublic,
    summary="The physeme store: a set and its phones",
    responses=_errors,
)
def get_physemes(
    session: ReadSessionDep,
    version: Annotated[
        int | None, Query(ge=1, le=2**31 - 1, description="A set version (default: current).")
    ] = None,
) -> PhysemeStorePublic:
    """The current set (or the one of ``version``) with count, mean duration and mean
    quality per phone."""
    physeme_set = _chosen(session, version)
    return PhysemeStorePublic(
        set=_public(physeme_set),
        phones=[
            PhoneStatisticsPublic(
                phone=s.label,
                count=s.count,
                mean_duration_s=s.mean_duration_s,
                mean_quality=s.mean_quality,
            )
            for s in phone_statistics(session, physeme_set.id)
        ],
    )


@router.get(
    "/physemes/sets",
    response_model=PhysemeSetListPublic,
    summary="Every version of the physeme store",
    responses={k: v for k, v in _errors.items() if k != 404},
)
def list_physeme_sets(session: ReadSessionDep) -> PhysemeSetListPublic:
    """Every set, newest version first, whatever its state."""
    return PhysemeSetListPublic(items=[_public(s) for s in list_sets(session)])
