"""/healthz and /metrics: public, truthful about the database, parseable."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
from physeme.api import ApiSettings, create_app
from physeme.store import StoreSettings, head_revision, make_engine
from prometheus_client.parser import text_string_to_metric_families


def _samples(text: str) -> list[Any]:
    return [
        s for family in text_string_to_metric_families(text) for s in family.samples
    ]


def test_health_is_ok_at_head(client: httpx.Client) -> None:
    response = client.get("/healthz")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok" and body["database"] == "ok"
    assert body["migration"] == {"current": head_revision(), "head": head_revision()}


def test_health_is_503_before_migration_and_when_the_database_is_gone(
    serve_app: Any, tmp_path: Path
) -> None:
    fresh = make_engine(f"sqlite:///{tmp_path / 'fresh.db'}")
    url = serve_app(create_app(ApiSettings(data_roots=[tmp_path]), engine=fresh))
    body = httpx.get(f"{url}/healthz").json()
    assert body["status"] == "unavailable" and body["database"] == "ok"
    assert body["migration"]["current"] is None
    # Nothing listens on port 1: every request that needs the database is a clean 503.
    gone = make_engine(
        "postgresql+psycopg://nobody@127.0.0.1:1/none",
        StoreSettings(),
    )
    url = serve_app(create_app(ApiSettings(data_roots=[tmp_path]), engine=gone))
    health = httpx.get(f"{url}/healthz")
    assert health.status_code == 503 and health.json()["database"] == "unreachable"
    jobs = httpx.get(
        f"{url}/v1/jobs", headers={"Authorization": "Bearer phy_1_" + "a" * 43}
    )
    assert jobs.status_code == 503
    assert jobs.json()["error"]["code"] == "database_unavailable"
    metrics = httpx.get(f"{url}/metrics")
    assert metrics.status_code == 200
    up = [s for s in _samples(metrics.text) if s.name == "physeme_store_up"]
    assert up[0].value == 0.0


def test_metrics_count_requests_by_route_jobs_by_state_and_frames(
    submitter: httpx.Client, client: httpx.Client, job_body: dict[str, Any]
) -> None:
    job_id = submitter.post(
        "/v1/jobs", json=job_body, headers={"Idempotency-Key": "m"}
    ).json()["id"]
    for _ in range(3):
        assert submitter.get(f"/v1/jobs/{job_id}").status_code == 200
    assert submitter.get("/v1/jobs/424242").status_code == 404
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    samples = _samples(response.text)

    def value(name: str, **labels: str) -> float:
        matching = [
            s.value
            for s in samples
            if s.name == name and all(s.labels.get(k) == v for k, v in labels.items())
        ]
        assert matching, (name, labels)
        return float(sum(matching))

    route = "/v1/jobs/{job_id}"
    assert (
        value("physeme_api_requests_total", route=route, status="200", method="GET")
        >= 3
    )
    assert value("physeme_api_requests_total", route=route, status="404") >= 1
    assert value("physeme_api_requests_total", route="/v1/jobs", status="202") >= 1
    assert (
        value("physeme_api_request_duration_seconds_count", route=route, status="200")
        >= 3
    )
    assert (
        value("physeme_api_request_duration_seconds_bucket", route=route, le="+Inf")
        >= 3
    )
    assert value("physeme_jobs", state="pending") == 1
    assert value("physeme_jobs", state="completed") == 0
    assert value("physeme_frames_committed_total", status="converged") == 0
    assert value("physeme_store_up") == 1
    # Raw paths never become labels: ids would make the label set unbounded.
    assert not any(f"/v1/jobs/{job_id}" == s.labels.get("route") for s in samples)


def test_status_reuses_progress_briefly_but_sees_state_changes_at_once(
    serve_app: Any, engine: Any, tokens: Any, seeded: Any, sessions: Any, tmp_path: Path
) -> None:
    from physeme.jobs import FrameStatus, JobState, transition
    from physeme.store import FrameRow, create_job, get_job, upsert_frame_results

    settings = ApiSettings(data_roots=[tmp_path], progress_cache_s=30)
    url = serve_app(create_app(settings, engine=engine))
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="cache",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
            capture_id=seeded.capture_id,
        )
        transition(job, JobState.RUNNING)
        job_id, take_id = job.id, seeded.take_ids[0]

    def commit(frame: int) -> None:
        row = FrameRow(
            job_id,
            take_id,
            frame,
            FrameStatus.CONVERGED,
            [0.1] * 4,
            [0, 0, 0],
            None,
            0.5,
            1.0,
            1,
            1,
            0.1,
        )
        with sessions.begin() as session:
            upsert_frame_results(session, [row])

    headers = {"Authorization": f"Bearer {tokens.viewer}"}
    with httpx.Client(base_url=url, headers=headers) as http:
        commit(0)
        assert http.get(f"/v1/jobs/{job_id}").json()["frames_done"] == 1
        commit(1)
        assert http.get(f"/v1/jobs/{job_id}").json()["frames_done"] == 1  # reused
        with sessions.begin() as session:
            transition(get_job(session, job_id), JobState.CANCELLED, reason="test")
        now = http.get(f"/v1/jobs/{job_id}").json()
        assert now["state"] == "cancelled" and now["frames_done"] == 2


def test_cors_is_off_by_default_and_on_for_configured_origins(
    serve_app: Any, engine: Any, client: httpx.Client, tmp_path: Path
) -> None:
    preflight = {
        "Origin": "https://ui.example",
        "Access-Control-Request-Method": "GET",
        "Access-Control-Request-Headers": "Authorization",
    }
    off = client.options("/v1/jobs", headers=preflight)
    assert "access-control-allow-origin" not in off.headers
    settings = ApiSettings(data_roots=[tmp_path], cors_origins=["https://ui.example"])
    url = serve_app(create_app(settings, engine=engine))
    on = httpx.options(f"{url}/v1/jobs", headers=preflight)
    assert on.status_code == 200
    assert on.headers["access-control-allow-origin"] == "https://ui.example"
