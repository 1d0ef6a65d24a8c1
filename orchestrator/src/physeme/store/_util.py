"""Helpers shared by the store functions (not part of the public API)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

_T = TypeVar("_T")


def insert_or_get(
    session: Session, new: _T, find_existing: Callable[[], _T | None]
) -> tuple[_T, bool]:
    """Inserts ``new`` in a savepoint; on a unique-constraint clash returns the existing row.

    Race-safe: the database's unique constraint decides, not a read before the write.
    When two transactions insert the same key at once, PostgreSQL makes the second wait
    for the first and then fails it, and the lookup (a new statement, so a new snapshot
    under READ COMMITTED) sees the winner's row. With SQLite's ``BEGIN IMMEDIATE`` the
    transactions never overlap at all.

    Args:
        session: The caller's session; only a savepoint is committed or rolled back.
        new: A transient ORM object.
        find_existing: Looks the clashing row up by its unique key.

    Returns:
        ``(row, created)``.

    Raises:
        IntegrityError: The insert failed for another reason (a foreign key, a check),
            or the clashing row vanished twice in a row.
    """
    for attempt in range(2):
        try:
            with session.begin_nested():
                session.add(new)
                session.flush()
            return new, True
        except IntegrityError:
            existing = find_existing()
            if existing is not None:
                return existing, False
            # Either the clashing writer rolled back (try once more) or the insert broke
            # another constraint (it will fail again, and that error is the caller's).
            if attempt == 1:
                raise
    raise AssertionError("unreachable")
