"""API tokens: created with a secret shown once, verified by hash, revoked.

A token reads ``phy_<id>_<secret>``. The store keeps only the SHA-256 of ``<secret>``;
verifying looks the row up by ``<id>`` and compares digests in constant time, so neither
the database nor the timing of a failed check gives the secret away. The secret has 256
bits of entropy, so a fast hash (no salt, no stretching) is the right tool here.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from physeme.jobs.states import utc_now
from physeme.store.errors import NotFoundError
from physeme.store.models import ApiToken, TokenRole

#: Prefix of every token, so a leaked one is easy to recognise (and to scan for).
TOKEN_PREFIX = "phy"
_MAX_TOKEN_ID = 2**31 - 1
_TOKEN_RE = re.compile(rf"^{TOKEN_PREFIX}_([0-9]{{1,18}})_([A-Za-z0-9_-]{{43}})$")


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def create_token(session: Session, *, name: str, role: TokenRole) -> tuple[ApiToken, str]:
    """Creates a token.

    Returns:
        ``(token row, token string)``. The string is the only copy of the secret: show it
        to the user once; it cannot be recovered.
    """
    secret = secrets.token_urlsafe(32)
    token = ApiToken(name=name, role=TokenRole(role), secret_sha256=_digest(secret))
    session.add(token)
    session.flush()
    return token, f"{TOKEN_PREFIX}_{token.id}_{secret}"


def verify_token(session: Session, presented: str) -> ApiToken | None:
    """The active token that ``presented`` is, or None (malformed, unknown, wrong, revoked)."""
    match = _TOKEN_RE.match(presented.strip())
    if match is None:
        return None
    token_id = int(match.group(1))
    # Ids are 32-bit integer keys; a longer id cannot exist (and PostgreSQL
    # would reject the lookup with an error instead of "not found").
    token = session.get(ApiToken, token_id) if token_id <= _MAX_TOKEN_ID else None
    expected = token.secret_sha256 if token is not None else _digest("")
    matches = hmac.compare_digest(_digest(match.group(2)), expected)
    if token is None or not matches or not token.is_active:
        return None
    return token


def revoke_token(session: Session, token_id: int) -> ApiToken:
    """Revokes a token (idempotent: revoking it again keeps the first revocation time).

    Raises:
        NotFoundError: No such token.
    """
    token = session.get(ApiToken, token_id)
    if token is None:
        raise NotFoundError(f"API token {token_id} not found")
    if token.revoked_at is None:
        token.revoked_at = utc_now()
        session.flush()
    return token


def list_tokens(session: Session, *, include_revoked: bool = False) -> list[ApiToken]:
    """Tokens in creation order (no secrets: the store has none)."""
    statement = select(ApiToken).order_by(ApiToken.id)
    if not include_revoked:
        statement = statement.where(ApiToken.revoked_at.is_(None))
    return list(session.scalars(statement))
