"""Bearer-token auth: 401 without or with a bad token, 403 with the wrong role."""

from __future__ import annotations

from typing import Any

import httpx
import pytest


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/v1/jobs"),
        ("GET", "/v1/jobs/1"),
        ("GET", "/v1/jobs/1/frames"),
        ("POST", "/v1/jobs/1/cancel"),
        ("POST", "/v1/jobs"),
        ("GET", "/v1/captures"),
        ("GET", "/v1/models"),
    ],
)
def test_every_v1_route_needs_a_token(
    client: httpx.Client, method: str, path: str
) -> None:
    response = client.request(method, path, json={} if method == "POST" else None)
    assert response.status_code == 401
    assert response.headers["WWW-Authenticate"].startswith("Bearer")
    assert response.json()["error"]["code"] == "unauthorized"


def test_bad_malformed_and_revoked_tokens_are_401(
    client: httpx.Client, tokens: Any
) -> None:
    viewer = tokens.viewer
    prefix, token_id, raw = viewer.split("_", 2)
    wrong_secret = f"{prefix}_{token_id}_{'A' * 43}"
    huge_id = f"phy_{'9' * 18}_{raw}"  # beyond a 32-bit id column
    for presented in (
        wrong_secret,
        "nonsense",
        tokens.revoked,
        f"phy_999999_{raw}",
        huge_id,
    ):
        response = client.get(
            "/v1/jobs", headers={"Authorization": f"Bearer {presented}"}
        )
        assert response.status_code == 401, presented
        assert 'error="invalid_token"' in response.headers["WWW-Authenticate"]
    basic = client.get("/v1/jobs", headers={"Authorization": "Basic dXNlcjpwYXNz"})
    assert basic.status_code == 401


def test_viewer_reads_but_cannot_submit_or_cancel(
    viewer: httpx.Client, job_body: dict[str, object]
) -> None:
    assert viewer.get("/v1/jobs").status_code == 200
    assert viewer.get("/v1/captures").status_code == 200
    refused = viewer.post("/v1/jobs", json=job_body, headers={"Idempotency-Key": "v-1"})
    assert refused.status_code == 403
    error = refused.json()["error"]
    assert error["code"] == "forbidden" and "submitter" in error["message"]
    assert viewer.post("/v1/jobs/1/cancel").status_code == 403


def test_admin_can_do_what_a_submitter_can(
    live: Any, tokens: Any, job_body: dict[str, object]
) -> None:
    with httpx.Client(
        base_url=live.url,
        headers={"Authorization": f"Bearer {tokens.admin}"},
    ) as admin:
        created = admin.post(
            "/v1/jobs", json=job_body, headers={"Idempotency-Key": "a-1"}
        )
        assert created.status_code == 202
        job_id = created.json()["id"]
        assert admin.post(f"/v1/jobs/{job_id}/cancel").status_code == 200


def test_health_metrics_and_docs_are_public(client: httpx.Client) -> None:
    assert client.get("/healthz").status_code == 200
    assert client.get("/metrics").status_code == 200
    assert client.get("/openapi.json").status_code == 200
    assert client.get("/docs").status_code == 200
