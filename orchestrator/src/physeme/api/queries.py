"""Read queries the REST service needs beyond the store's functions.

Thin and read-only, like the store's functions: they take the caller's session and
never commit. Keyset pagination throughout (a page is "the next ``limit`` rows after the
cursor"), so a page costs the same however deep it is and a row inserted meanwhile never
shifts the pages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import and_, case, func, or_, select
from sqlalchemy.orm import Session, selectinload

from physeme.jobs.states import FrameStatus
from physeme.store import Capture, FrameResult, Model, Take


def frame_counts(session: Session, job_ids: Sequence[int]) -> dict[int, tuple[int, int]]:
    """``{job id: (frames done, frames failed)}`` for these jobs, in one query."""
    if not job_ids:
        return {}
    failed = FrameResult.status == FrameStatus.FAILED
    rows = session.execute(
        select(
            FrameResult.job_id,
            func.sum(case((failed, 0), else_=1)),
            func.sum(case((failed, 1), else_=0)),
        )
        .where(FrameResult.job_id.in_(list(job_ids)))
        .group_by(FrameResult.job_id)
    )
    return {int(job_id): (int(done), int(bad)) for job_id, done, bad in rows}


def model_by_hash(session: Session, content_hash: str) -> Model | None:
    """The model with this content hash (lowercase hex), if any."""
    return session.scalars(select(Model).where(Model.content_hash == content_hash)).first()


def takes_by_name(session: Session, capture_id: int, names: Sequence[str]) -> list[Take]:
    """The capture's takes with these names, in the order given (missing ones left out)."""
    found = {
        t.name: t
        for t in session.scalars(
            select(Take).where(Take.capture_id == capture_id, Take.name.in_(list(names)))
        )
    }
    return [found[n] for n in names if n in found]


def capture_takes(session: Session, capture_id: int) -> list[Take]:
    """All takes of a capture, in id order."""
    return list(
        session.scalars(select(Take).where(Take.capture_id == capture_id).order_by(Take.id))
    )


_MAX_INT32 = 2**31 - 1


@dataclass(frozen=True)
class FrameCursor:
    """Position after the last frame of a page: ``"<take_id>:<frame>"`` on the wire."""

    take_id: int
    frame: int

    def __str__(self) -> str:
        return f"{self.take_id}:{self.frame}"

    @classmethod
    def parse(cls, text: str) -> FrameCursor:
        """Parses ``"<take_id>:<frame>"``; ValueError unless both are 32-bit and >= 0."""
        take_id, sep, frame = text.partition(":")
        if not (sep and take_id.isdigit() and frame.isdigit()):
            raise ValueError(f"cursor {text!r} is not '<take_id>:<frame>'")
        cursor = cls(int(take_id), int(frame))
        if max(cursor.take_id, cursor.frame) > _MAX_INT32:
            raise ValueError(f"cursor {text!r} is out of range")
        return cursor


@dataclass(frozen=True)
class FramePage:
    """One page of frame results with their takes' names."""

    rows: list[tuple[FrameResult, str]]
    next_cursor: FrameCursor | None


def frame_page(
    session: Session,
    job_id: int,
    *,
    limit: int,
    cursor: FrameCursor | None = None,
    take: str | None = None,
    status: FrameStatus | None = None,
) -> FramePage:
    """A job's frame results in (take id, frame) order, ``limit`` after ``cursor``.

    Args:
        take: Only the take of this name.
        status: Only frames with this status.
    """
    statement = (
        select(FrameResult, Take.name)
        .join(Take, Take.id == FrameResult.take_id)
        .where(FrameResult.job_id == job_id)
    )
    if cursor is not None:
        statement = statement.where(
            or_(
                FrameResult.take_id > cursor.take_id,
                and_(FrameResult.take_id == cursor.take_id, FrameResult.frame > cursor.frame),
            )
        )
    if take is not None:
        statement = statement.where(Take.name == take)
    if status is not None:
        statement = statement.where(FrameResult.status == status)
    statement = statement.order_by(FrameResult.take_id, FrameResult.frame).limit(limit + 1)
    rows = [(row[0], str(row[1])) for row in session.execute(statement)]
    more = len(rows) > limit
    rows = rows[:limit]
    last = rows[-1][0] if more else None
    return FramePage(rows=rows, next_cursor=FrameCursor(last.take_id, last.frame) if last else None)


def capture_page(
    session: Session, *, limit: int, cursor: int | None = None
) -> tuple[list[Capture], int | None]:
    """Captures oldest first with their takes, ``limit`` after id ``cursor``."""
    statement = select(Capture).options(selectinload(Capture.takes)).order_by(Capture.id)
    if cursor is not None:
        statement = statement.where(Capture.id > cursor)
    rows = list(session.scalars(statement.limit(limit + 1)))
    more = len(rows) > limit
    rows = rows[:limit]
    return rows, rows[-1].id if more else None


def model_page(
    session: Session, *, limit: int, cursor: int | None = None
) -> tuple[list[Model], int | None]:
    """Face models oldest first, ``limit`` after id ``cursor``."""
    statement = select(Model).order_by(Model.id)
    if cursor is not None:
        statement = statement.where(Model.id > cursor)
    rows = list(session.scalars(statement.limit(limit + 1)))
    more = len(rows) > limit
    rows = rows[:limit]
    return rows, rows[-1].id if more else None
