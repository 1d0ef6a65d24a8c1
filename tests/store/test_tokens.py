"""API tokens: the secret is shown once, stored only as a hash, verified and revoked."""

from __future__ import annotations

import hashlib

import pytest
from physeme.store import (
    ApiToken,
    NotFoundError,
    TokenRole,
    create_token,
    list_tokens,
    revoke_token,
    verify_token,
)
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker


def test_a_token_verifies_and_only_its_hash_is_stored(
    sessions: sessionmaker[Session],
) -> None:
    with sessions.begin() as session:
        token, secret = create_token(session, name="ci", role=TokenRole.SUBMITTER)
    with sessions() as session:
        stored = session.scalars(select(ApiToken)).one()
        assert secret.startswith(f"phy_{stored.id}_")
        raw = secret.split("_", 2)[2]  # the secret itself may contain "_"
        assert stored.secret_sha256 == hashlib.sha256(raw.encode()).hexdigest()
        assert raw not in stored.secret_sha256
        verified = verify_token(session, secret)
        assert verified is not None and verified.id == token.id
        assert verified.role is TokenRole.SUBMITTER


def test_wrong_or_malformed_tokens_do_not_verify(session: Session) -> None:
    token, secret = create_token(session, name="a", role=TokenRole.VIEWER)
    prefix, token_id, raw = secret.split("_", 2)
    flipped = raw[:-1] + ("A" if raw[-1] != "A" else "B")
    for presented in [
        f"{prefix}_{token_id}_{flipped}",  # wrong secret
        f"{prefix}_{token.id + 1}_{raw}",  # right secret, wrong id
        f"{prefix}_{token_id}_{raw}x",  # too long
        raw,  # no prefix
        "",
        "Bearer " + secret,
    ]:
        assert verify_token(session, presented) is None, presented


def test_a_revoked_token_no_longer_verifies(sessions: sessionmaker[Session]) -> None:
    with sessions.begin() as session:
        token, secret = create_token(session, name="old", role=TokenRole.ADMIN)
        keep, _ = create_token(session, name="new", role=TokenRole.VIEWER)
    with sessions.begin() as session:
        revoked = revoke_token(session, token.id)
        first_time = revoked.revoked_at
        assert first_time is not None
        assert revoke_token(session, token.id).revoked_at == first_time
    with sessions() as session:
        assert verify_token(session, secret) is None
        assert [t.id for t in list_tokens(session)] == [keep.id]
        assert [t.id for t in list_tokens(session, include_revoked=True)] == [
            token.id,
            keep.id,
        ]
        with pytest.raises(NotFoundError):
            revoke_token(session, 999)


def test_roles_include_the_lower_ones() -> None:
    assert TokenRole.ADMIN.allows(TokenRole.SUBMITTER)
    assert TokenRole.SUBMITTER.allows(TokenRole.VIEWER)
    assert TokenRole.VIEWER.allows(TokenRole.VIEWER)
    assert not TokenRole.VIEWER.allows(TokenRole.SUBMITTER)
    assert not TokenRole.SUBMITTER.allows(TokenRole.ADMIN)
