"""Request dependencies: database sessions and the authenticated caller.

Routes declare what they need with the ``Annotated`` aliases below::

    def get_job(job_id: JobId, session: ReadSessionDep, caller: ViewerDep) -> JobPublic: ...

A session dependency owns its request's transaction: it commits when the route returns
(before the response is sent, so a client never sees an answer the database has not
kept) and rolls back when it raises. Store functions only flush.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker

from physeme.api.errors import ApiError
from physeme.api.progress import ProgressCache
from physeme.api.schemas import MAX_ID
from physeme.api.settings import ApiSettings
from physeme.store import TokenRole, verify_token


@dataclass(frozen=True)
class AppState:
    """What the routes share, kept on ``app.state.physeme``.

    Attributes:
        settings: The service's settings.
        sessions: Sessions for requests that write (SQLite: ``BEGIN IMMEDIATE``).
        read_sessions: Sessions for requests that only read (SQLite: deferred ``BEGIN``,
            so readers run beside a writer under WAL); the same factory on PostgreSQL.
        progress: The job-progress cache of the status route.
    """

    settings: ApiSettings
    sessions: sessionmaker[Session]
    read_sessions: sessionmaker[Session]
    progress: ProgressCache


def app_state(request: Request) -> AppState:
    """The application's shared state."""
    state = request.app.state.physeme
    assert isinstance(state, AppState)
    return state


StateDep = Annotated[AppState, Depends(app_state)]


def _write_session(state: StateDep) -> Iterator[Session]:
    with state.sessions.begin() as session:
        yield session


def _read_session(state: StateDep) -> Iterator[Session]:
    with state.read_sessions.begin() as session:
        yield session


#: A session whose transaction commits when the route returns (for routes that write).
SessionDep = Annotated[Session, Depends(_write_session, scope="function")]
#: A session for routes that only read.
ReadSessionDep = Annotated[Session, Depends(_read_session, scope="function")]

#: A positive 32-bit id in a path.
JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="The job's id.")]

_bearer = HTTPBearer(
    auto_error=False,
    scheme_name="ApiToken",
    description="An API token, `phy_<id>_<secret>` (from `physeme token create`).",
)


@dataclass(frozen=True)
class Caller:
    """Who made the request: the verified API token.

    Attributes:
        token_id: The token's id.
        name: Who or what holds it.
        role: What it may do.
    """

    token_id: int
    name: str
    role: TokenRole


def _unauthorized(message: str, error: str | None) -> ApiError:
    challenge = 'Bearer realm="physeme"'
    if error:
        challenge += f', error="{error}"'
    return ApiError(401, "unauthorized", message, headers={"WWW-Authenticate": challenge})


_TOKEN_ID = re.compile(r"^[A-Za-z]+_([0-9]+)_")


def _id_fits(presented: str) -> bool:
    # The store's token format allows ids of up to 18 digits, but the id column is
    # 32-bit: PostgreSQL refuses to compare with a larger number (a 500, not a 401).
    match = _TOKEN_ID.match(presented)
    return match is None or int(match.group(1)) <= MAX_ID


def _caller(
    session: ReadSessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Caller:
    if credentials is None:
        raise _unauthorized("this needs an API token: send 'Authorization: Bearer <token>'", None)
    presented = credentials.credentials.strip()
    token = verify_token(session, presented) if _id_fits(presented) else None
    if token is None:
        raise _unauthorized("the API token is invalid or revoked", "invalid_token")
    return Caller(token_id=token.id, name=token.name, role=TokenRole(token.role))


def require_role(role: TokenRole) -> Callable[[Caller], Caller]:
    """A dependency that lets the request through if the caller's role includes ``role``."""

    def check(caller: Annotated[Caller, Depends(_caller)]) -> Caller:
        if not caller.role.allows(role):
            raise ApiError(
                403,
                "forbidden",
                f"this needs the {role} role; token {caller.name!r} has {caller.role}",
            )
        return caller

    return check


#: The caller, with at least the viewer role (every /v1 route).
ViewerDep = Annotated[Caller, Depends(_caller)]
#: The caller, with at least the submitter role (submitting and cancelling jobs).
SubmitterDep = Annotated[Caller, Depends(require_role(TokenRole.SUBMITTER))]
#: The caller, with the admin role.
AdminDep = Annotated[Caller, Depends(require_role(TokenRole.ADMIN))]
#: Attach to a router so none of its routes can go unauthenticated.
authenticated = Depends(_caller)
