"""Face models, captures and takes: registered once by content hash, then referenced."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from physeme.store._util import insert_or_get
from physeme.store.errors import NotFoundError
from physeme.store.models import Capture, Model, Take


def register_model(
    session: Session,
    *,
    name: str,
    content_hash: str,
    path: str,
    node_count: int,
    element_count: int,
    muscle_count: int,
    marker_count: int,
) -> tuple[Model, bool]:
    """Adds a face model, or returns the one with the same content hash.

    Returns:
        ``(model, created)``; an existing model is returned unchanged.
    """
    model = Model(
        name=name,
        content_hash=content_hash,
        path=path,
        node_count=node_count,
        element_count=element_count,
        muscle_count=muscle_count,
        marker_count=marker_count,
    )
    return insert_or_get(
        session,
        model,
        lambda: session.scalars(select(Model).where(Model.content_hash == content_hash)).first(),
    )


@dataclass(frozen=True)
class TakeSpec:
    """One take of a capture being registered.

    Attributes:
        name: Unique within the capture.
        content_hash: SHA-256 (hex) of the take's arrays.
        path: Where the arrays are.
        frame_count: Frames in the take.
        rate_hz: Capture rate, frames per second.
        marker_count: Markers per frame.
        phones: The take's phone timeline as JSON (``PhoneTimeline.model_dump``), if
            labelled.
    """

    name: str
    content_hash: str
    path: str
    frame_count: int
    rate_hz: float
    marker_count: int
    phones: list[dict[str, Any]] | None = None


def register_capture(
    session: Session, *, name: str, content_hash: str, path: str, takes: Sequence[TakeSpec]
) -> tuple[Capture, bool]:
    """Adds a capture with its takes, or returns the one with the same content hash.

    Returns:
        ``(capture, created)``; an existing capture is returned unchanged.
    """
    capture = Capture(
        name=name,
        content_hash=content_hash,
        path=path,
        takes=[
            Take(
                name=t.name,
                content_hash=t.content_hash,
                path=t.path,
                frame_count=t.frame_count,
                rate_hz=t.rate_hz,
                marker_count=t.marker_count,
                phones=t.phones,
            )
            for t in takes
        ],
    )
    return insert_or_get(
        session,
        capture,
        lambda: session.scalars(
            select(Capture).where(Capture.content_hash == content_hash)
        ).first(),
    )


def get_model(session: Session, model_id: int) -> Model:
    """The model with this id, or NotFoundError."""
    model = session.get(Model, model_id)
    if model is None:
        raise NotFoundError(f"model {model_id} not found")
    return model


def get_capture(session: Session, capture_id: int) -> Capture:
    """The capture with this id, or NotFoundError."""
    capture = session.get(Capture, capture_id)
    if capture is None:
        raise NotFoundError(f"capture {capture_id} not found")
    return capture


def get_takes(session: Session, take_ids: Sequence[int]) -> list[Take]:
    """The takes with these ids, in the order given; NotFoundError names any missing."""
    found = {t.id: t for t in session.scalars(select(Take).where(Take.id.in_(set(take_ids))))}
    missing = [i for i in take_ids if i not in found]
    if missing:
        raise NotFoundError(f"take(s) {', '.join(map(str, missing))} not found")
    return [found[i] for i in take_ids]
