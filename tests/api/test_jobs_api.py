"""Jobs over REST: idempotent submission, listing, progress, frames, cancelling."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from physeme.jobs import FrameStatus, JobState, plan_shards, transition
from physeme.store import (
    FrameRow,
    count_jobs,
    create_shards,
    get_job,
    list_shards,
    upsert_frame_results,
)
from sqlalchemy.orm import Session, sessionmaker


def submit(http: httpx.Client, body: dict[str, Any], key: str) -> httpx.Response:
    return http.post("/v1/jobs", json=body, headers={"Idempotency-Key": key})


def run_job(
    sessions: sessionmaker[Session],
    job_id: int,
    *,
    failed_every: int = 0,
    finish: bool = True,
) -> int:
    """Plans the job, commits a result for every frame (some failed) and completes it."""
    with sessions.begin() as session:
        job = get_job(session, job_id)
        plan = plan_shards(
            {t.id: t.frame_count for t in job.takes}, shard_count=len(job.takes)
        )
        create_shards(session, job, plan)
        transition(job, JobState.RUNNING)
        rows = []
        for take in job.takes:
            for frame in range(take.frame_count):
                failed = failed_every and frame % failed_every == failed_every - 1
                rows.append(
                    FrameRow(
                        job_id=job.id,
                        take_id=take.id,
                        frame=frame,
                        status=FrameStatus.FAILED if failed else FrameStatus.CONVERGED,
                        activations=np.linspace(0.0, 1.0, 4) * (frame % 3) / 2,
                        jaw=np.array([0.1, 0.0, 0.0]),
                        head_pose=None,
                        marker_rms_mm=None if failed else 0.5 + frame / 100,
                        marker_max_mm=None if failed else 1.0 + frame / 100,
                        lm_iterations=3,
                        newton_iterations=12,
                        seconds=0.25,
                    )
                )
        upsert_frame_results(session, rows)
        if finish:
            transition(job, JobState.COMPLETED)
        return len(rows)


def test_submit_answers_202_with_location_and_the_job(
    submitter: httpx.Client, job_body: dict[str, Any], seeded: Any
) -> None:
    response = submit(submitter, job_body, "key-1")
    assert response.status_code == 202
    job = response.json()
    assert response.headers["Location"] == f"/v1/jobs/{job['id']}"
    assert response.headers["Idempotent-Replayed"] == "false"
    assert job["state"] == "pending" and job["kind"] == "inverse"
    assert job["model_id"] == seeded.model_id and job["capture_id"] == seeded.capture_id
    assert [t["name"] for t in job["takes"]] == ["take-0", "take-1"]
    # Defaults are filled in: the stored options are what the job runs with.
    assert job["options"]["temporal_weight"] == 0.2
    assert job["options"]["max_lm_iterations"] == 50
    again = submitter.get(response.headers["Location"])
    assert again.status_code == 200 and again.json()["id"] == job["id"]


def test_the_same_key_twice_is_one_job_and_a_different_body_is_409(
    submitter: httpx.Client,
    job_body: dict[str, Any],
    seeded: Any,
    sessions: sessionmaker[Session],
) -> None:
    first = submit(submitter, job_body, "key-2")
    replay = submit(submitter, job_body, "key-2")
    assert (first.status_code, replay.status_code) == (202, 200)
    assert replay.json()["id"] == first.json()["id"]
    assert replay.headers["Idempotent-Replayed"] == "true"
    assert replay.headers["Location"] == first.headers["Location"]
    # The same job named another way (model by hash, takes by name, a default spelled
    # out) is the same submission.
    same = {
        **job_body,
        "model_id": None,
        "model_hash": "A" * 64,
        "takes": ["take-0", "take-1"],
        "options": {"temporal_weight": 0.2, "burn_in_frames": 5},
    }
    del same["model_id"]
    assert submit(submitter, same, "key-2").status_code == 200
    other = {**job_body, "takes": ["take-0"]}
    conflict = submit(submitter, other, "key-2")
    assert conflict.status_code == 409
    assert conflict.json()["error"]["code"] == "idempotency_conflict"
    with sessions() as session:
        assert count_jobs(session) == 1


def test_concurrent_submits_with_one_key_make_one_job(
    live: Any, tokens: Any, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    results: list[httpx.Response] = []
    barrier = threading.Barrier(8)

    def worker() -> None:
        with httpx.Client(
            base_url=live.url, headers={"Authorization": f"Bearer {tokens.submitter}"}
        ) as http:
            barrier.wait()
            results.append(submit(http, job_body, "racing-key"))

    threads = [threading.Thread(target=worker) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    codes = sorted(r.status_code for r in results)
    assert codes == [200] * 7 + [202], [r.text for r in results]
    assert len({r.json()["id"] for r in results}) == 1
    with sessions() as session:
        assert count_jobs(session) == 1


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"takes": ["take-0", "no-such-take"]}, "unknown_reference"),
        ({"model_id": 999}, "unknown_reference"),
        ({"capture_id": 999}, "unknown_reference"),
        ({"options": {"no_such_option": 1}}, "invalid_request"),
        ({"options": {"temporal_weight": -1}}, "invalid_request"),
        ({"options": {"max_lm_iterations": 10**9}}, "invalid_request"),
        ({"options": {"burn_in_frames": "many"}}, "invalid_request"),
        ({"options": {"jacobian": "sometimes"}}, "invalid_request"),
        ({"options": {"equilibrium_tolerance_n": 0}}, "invalid_request"),
        ({"options": {"equilibrium_tolerance_n": 100}}, "invalid_request"),
        ({"model_hash": "f" * 64}, "invalid_request"),  # both model_id and model_hash
        ({"kind": "forward"}, "invalid_request"),  # forward needs signal_path
        ({"kind": "sideways"}, "invalid_request"),
        ({"takes": []}, "invalid_request"),
        ({"unexpected": True}, "invalid_request"),
        ({"options": {"output_dir": "/etc"}}, "path_outside_data_roots"),
        ({"options": {"output_dir": "runs/../../escape"}}, "path_outside_data_roots"),
        ({"options": {"output_dir": "../escape"}}, "path_outside_data_roots"),
    ],
)
def test_a_bad_submission_is_422_with_a_clear_error(
    submitter: httpx.Client, job_body: dict[str, Any], change: dict[str, Any], code: str
) -> None:
    response = submit(submitter, {**job_body, **change}, "bad")
    assert response.status_code == 422, response.text
    error = response.json()["error"]
    assert error["code"] == code and error["message"]


def test_non_finite_numbers_and_broken_json_are_422(
    submitter: httpx.Client, job_body: dict[str, Any]
) -> None:
    body = (
        f'{{"model_id": {job_body["model_id"]}, "capture_id": {job_body["capture_id"]}, '
        '"options": {"temporal_weight": NaN}}'
    )
    headers = {"Idempotency-Key": "nan", "Content-Type": "application/json"}
    assert submitter.post("/v1/jobs", content=body, headers=headers).status_code == 422
    broken = submitter.post("/v1/jobs", content=b'{"model_id": ', headers=headers)
    assert broken.status_code == 422
    assert broken.json()["error"]["code"] == "invalid_request"


def test_the_idempotency_key_is_required_and_checked(
    submitter: httpx.Client, job_body: dict[str, Any]
) -> None:
    missing = submitter.post("/v1/jobs", json=job_body)
    assert missing.status_code == 422
    assert "Idempotency-Key" in missing.json()["error"]["message"]
    assert submit(submitter, job_body, "k" * 201).status_code == 422


def test_paths_resolve_inside_the_data_roots(
    submitter: httpx.Client, job_body: dict[str, Any], live: Any, tmp_path: Path
) -> None:
    inside = submit(submitter, {**job_body, "options": {"output_dir": "runs/a"}}, "p-1")
    assert inside.status_code == 202
    assert inside.json()["options"]["output_dir"] == str(live.data_root / "runs" / "a")
    absolute = {"output_dir": str(live.data_root / "b")}
    assert (
        submit(submitter, {**job_body, "options": absolute}, "p-2").status_code == 202
    )
    # A symlink inside the root that leads out of it is refused.
    link = live.data_root / "sneaky"
    if not link.exists():
        link.symlink_to(tmp_path)
    sneaky = submit(
        submitter, {**job_body, "options": {"output_dir": "sneaky/x"}}, "p-3"
    )
    assert sneaky.status_code == 422
    assert sneaky.json()["error"]["code"] == "path_outside_data_roots"
    forward = {
        **job_body,
        "kind": "forward",
        "options": {"signal_path": "signals/hello.npz"},
    }
    created = submit(submitter, forward, "p-4")
    assert created.status_code == 202 and created.json()["kind"] == "forward"
    outside = {**forward, "options": {"signal_path": "/tmp/../etc/passwd"}}
    assert submit(submitter, outside, "p-5").status_code == 422


def test_an_oversize_body_is_413(
    submitter: httpx.Client, job_body: dict[str, Any]
) -> None:
    big = {**job_body, "takes": ["t" * 100] * 1000}  # ~100 KB > the 64 KiB test limit
    response = submit(submitter, big, "big")
    assert response.status_code == 413
    assert response.json()["error"]["code"] == "payload_too_large"

    def chunks() -> Any:
        for _ in range(100):
            yield b" " * 1024

    streamed = submitter.post(
        "/v1/jobs",
        content=chunks(),
        headers={"Idempotency-Key": "big-2", "Content-Type": "application/json"},
    )
    assert streamed.status_code == 413


def test_listing_pages_round_trip(
    submitter: httpx.Client, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    ids = [submit(submitter, job_body, f"page-{i}").json()["id"] for i in range(7)]
    run_job(sessions, ids[2])
    seen: list[int] = []
    cursor: int | None = None
    pages = 0
    while True:
        params: dict[str, Any] = {"limit": 3}
        if cursor is not None:
            params["cursor"] = cursor
        page = submitter.get("/v1/jobs", params=params).json()
        seen += [j["id"] for j in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert pages == 3
    assert seen == sorted(ids, reverse=True)
    done = submitter.get("/v1/jobs", params={"state": "completed"}).json()["items"]
    assert [j["id"] for j in done] == [ids[2]]
    assert done[0]["frames_done"] == 65 and done[0]["frames_total"] == 65
    both = submitter.get(
        "/v1/jobs", params=[("state", "completed"), ("state", "pending")]
    )
    assert len(both.json()["items"]) == 7
    assert submitter.get("/v1/jobs", params={"kind": "forward"}).json()["items"] == []
    assert submitter.get("/v1/jobs", params={"limit": 201}).status_code == 422
    assert submitter.get("/v1/jobs", params={"limit": 0}).status_code == 422
    assert submitter.get("/v1/jobs", params={"state": "sleeping"}).status_code == 422
    assert submitter.get("/v1/jobs", params={"cursor": 2**40}).status_code == 422


def test_progress_reports_frames_eta_and_residuals(
    submitter: httpx.Client, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    job_id = submit(submitter, job_body, "progress").json()["id"]
    pending = submitter.get(f"/v1/jobs/{job_id}").json()
    assert pending["frames_total"] == 0 and pending["residual"] is None
    run_job(sessions, job_id, failed_every=5, finish=False)
    running = submitter.get(f"/v1/jobs/{job_id}").json()
    assert running["state"] == "running"
    assert running["frames_total"] == 65
    assert running["frames_failed"] == 8 + 5
    assert running["frames_done"] == 65 - 13
    assert running["frames_remaining"] == 0 and running["eta_seconds"] == 0.0
    assert running["fraction"] == 1.0
    residual = running["residual"]
    assert residual["count"] == 52 and 0.5 <= residual["p50"] <= residual["max"] < 1.0


def test_frames_page_through_with_optional_activations(
    submitter: httpx.Client, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    job_id = submit(submitter, job_body, "frames").json()["id"]
    total = run_job(sessions, job_id, failed_every=10)
    seen: list[tuple[str, int]] = []
    cursor: str | None = None
    while True:
        params: dict[str, Any] = {"limit": 30}
        if cursor:
            params["cursor"] = cursor
        page = submitter.get(f"/v1/jobs/{job_id}/frames", params=params)
        assert page.status_code == 200, page.text
        body = page.json()
        seen += [(f["take"], f["frame"]) for f in body["items"]]
        assert all(f["activations"] is None for f in body["items"])
        cursor = body["next_cursor"]
        if cursor is None:
            break
    assert len(seen) == total == len(set(seen))
    assert seen[:2] == [("take-0", 0), ("take-0", 1)] and seen[-1] == ("take-1", 24)
    first = submitter.get(
        f"/v1/jobs/{job_id}/frames", params=[("limit", 2), ("include", "activations")]
    ).json()["items"]
    assert len(first[1]["activations"]) == 4 and first[1]["jaw"] is None
    assert first[1]["lm_iterations"] == 3 and first[1]["seconds"] == 0.25
    failed = submitter.get(
        f"/v1/jobs/{job_id}/frames", params={"status": "failed", "take": "take-1"}
    ).json()["items"]
    assert [f["frame"] for f in failed] == [9, 19]
    assert failed[0]["marker_rms_mm"] is None
    bad = submitter.get(f"/v1/jobs/{job_id}/frames", params={"cursor": "x:1"})
    assert bad.status_code == 422
    assert submitter.get("/v1/jobs/424242/frames").status_code == 404


def test_cancel_pending_then_terminal_jobs_are_409(
    submitter: httpx.Client, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    pending_id = submit(submitter, job_body, "c-1").json()["id"]
    with sessions.begin() as session:
        job = get_job(session, pending_id)
        create_shards(
            session,
            job,
            plan_shards({t.id: t.frame_count for t in job.takes}, shard_count=3),
        )
    cancelled = submitter.post(f"/v1/jobs/{pending_id}/cancel")
    assert cancelled.status_code == 200
    assert cancelled.json()["state"] == "cancelled"
    assert "submitter" in cancelled.json()["error"]
    with sessions() as session:
        assert {str(s.state) for s in list_shards(session, pending_id)} == {"cancelled"}
    again = submitter.post(f"/v1/jobs/{pending_id}/cancel")
    assert again.status_code == 409 and again.json()["error"]["code"] == "job_terminal"

    done_id = submit(submitter, job_body, "c-2").json()["id"]
    run_job(sessions, done_id)
    refused = submitter.post(f"/v1/jobs/{done_id}/cancel")
    assert refused.status_code == 409
    error = refused.json()["error"]
    assert error["code"] == "job_terminal"
    assert "already completed" in error["message"]
    assert submitter.get(f"/v1/jobs/{done_id}").json()["state"] == "completed"


def test_running_job_cancels_with_its_shards(
    submitter: httpx.Client, job_body: dict[str, Any], sessions: sessionmaker[Session]
) -> None:
    job_id = submit(submitter, job_body, "c-3").json()["id"]
    run_job(sessions, job_id, finish=False)
    assert submitter.post(f"/v1/jobs/{job_id}/cancel").json()["state"] == "cancelled"


@pytest.mark.parametrize(
    ("path", "status"),
    [
        ("/v1/jobs/424242", 404),
        ("/v1/jobs/abc", 422),
        ("/v1/jobs/0", 422),
        ("/v1/jobs/99999999999999999999", 422),
        ("/v1/nothing-here", 404),
    ],
)
def test_bad_paths_answer_in_the_error_shape(
    submitter: httpx.Client, path: str, status: int
) -> None:
    response = submitter.get(path)
    assert response.status_code == status
    assert set(response.json()["error"]) == {"code", "message", "details"}
    wrong_method = submitter.delete("/v1/jobs")
    assert wrong_method.status_code == 405
    assert wrong_method.json()["error"]["code"] == "method_not_allowed"


def test_captures_and_models_list_in_pages(
    viewer: httpx.Client, seeded: Any, sessions: sessionmaker[Session]
) -> None:
    from physeme.store import register_model

    with sessions.begin() as session:
        for i in range(2):
            register_model(
                session,
                name=f"extra-{i}",
                content_hash=f"{i + 10:064x}",
                path="/m",
                node_count=1,
                element_count=1,
                muscle_count=1,
                marker_count=1,
            )
    captures = viewer.get("/v1/captures").json()
    assert captures["next_cursor"] is None
    (capture,) = captures["items"]
    assert capture["id"] == seeded.capture_id
    assert [(t["name"], t["frame_count"]) for t in capture["takes"]] == [
        ("take-0", 40),
        ("take-1", 25),
    ]
    first = viewer.get("/v1/models", params={"limit": 2}).json()
    assert len(first["items"]) == 2 and first["items"][0]["id"] == seeded.model_id
    rest = viewer.get("/v1/models", params={"cursor": first["next_cursor"]}).json()
    assert [m["name"] for m in rest["items"]] == ["extra-1"] and rest[
        "next_cursor"
    ] is None
