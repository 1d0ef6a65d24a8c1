"""``GET /v1/physemes`` and ``/v1/physemes/sets`` against a real server and store."""

from __future__ import annotations

from collections import Counter

import httpx
from physeme.physemes import extract_physemes
from physeme.physemes.synthetic import synthetic_take
from physeme.store.physemes import (
    SetValidation,
    build_set,
    switch_current,
    validate_set,
)
from sqlalchemy.orm import Session, sessionmaker

WORDS = [
    [("pau", 0.1), ("s", 0.1), ("iy", 0.15), ("p", 0.08), ("pau", 0.1)],
    [("pau", 0.1), ("p", 0.08), ("iy", 0.2), ("n", 0.08), ("pau", 0.1)],
]


def _switch_in(
    sessions: sessionmaker[Session], words: list, digest: str
) -> Counter[str]:
    physemes = []
    for seed, phones in enumerate(words):
        take, timeline = synthetic_take(f"word-{seed}", phones, muscles=2, seed=seed)
        physemes.extend(extract_physemes(take, timeline).physemes)
    with sessions.begin() as session:
        built = build_set(session, physemes, input_hash=digest, source="test")
        validate_set(session, built.id, SetValidation(max_out_of_bounds_fraction=1.0))
        switch_current(session, built.id)
    return Counter(p.label.value for p in physemes)


def test_no_set_yet_is_404(viewer: httpx.Client) -> None:
    response = viewer.get("/v1/physemes")
    assert response.status_code == 404
    assert "rebuild" in response.json()["error"]["message"]
    assert viewer.get("/v1/physemes/sets").json() == {"items": []}


def test_current_set_with_phone_statistics(
    viewer: httpx.Client, sessions: sessionmaker[Session]
) -> None:
    first = _switch_in(sessions, WORDS[:1], "a" * 64)
    second = _switch_in(sessions, WORDS, "b" * 64)  # more phones: no coverage loss
    body = viewer.get("/v1/physemes").json()
    assert body["set"]["version"] == 2 and body["set"]["state"] == "current"
    assert {p["phone"]: p["count"] for p in body["phones"]} == dict(second)
    assert all(0.0 <= p["mean_quality"] <= 1.0 for p in body["phones"])
    older = viewer.get("/v1/physemes", params={"version": 1}).json()
    assert {p["phone"]: p["count"] for p in older["phones"]} == dict(first)
    assert older["set"]["record_count"] == sum(first.values())
    versions = [s["version"] for s in viewer.get("/v1/physemes/sets").json()["items"]]
    assert versions == [2, 1]
    assert viewer.get("/v1/physemes", params={"version": 9}).status_code == 404
    assert viewer.get("/v1/physemes", params={"version": 0}).status_code == 422


def test_needs_a_token(client: httpx.Client) -> None:
    assert client.get("/v1/physemes").status_code == 401
