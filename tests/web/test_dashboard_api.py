"""The dashboard's routes over HTTP (uvicorn on loopback), on SQLite and PostgreSQL.

The live stream is read as a client reads it while the test moves a job along (planned,
running with heartbeats, frames committed, completed): every change arrives as a
snapshot, in order, and the stream ends after the terminal one. Also: the page and its
redirect, auth, worker health, the viewer's sequences (listing, manifest, raw arrays,
refusals) and a phone's activation curves from a real physeme set.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import threading
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from physeme.api import ApiSettings, create_app
from physeme.jobs import FrameStatus, JobState, ShardState, transition
from physeme.jobs.planner import PlannedShard
from physeme.jobs.states import utc_now
from physeme.store import (
    FrameRow,
    TokenRole,
    create_job,
    create_shards,
    create_token,
    get_job,
    list_shards,
    upsert_frame_results,
)
from physeme.web import WebSettings, write_sequence
from physeme.web.routes import worker_health
from physeme.web.schemas import ShardPublic
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker


def _load(name: str, path: Path) -> Any:
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


_api = _load(
    "physeme_tests_api_fixtures", Path(__file__).parents[1] / "api" / "conftest.py"
)
# Re-exported: pytest registers fixtures found in a test module's namespace.
postgres_url = _api.postgres_url
engine = _api.engine
sessions = _api.sessions
seed_catalog = _api.seed_catalog
start_server = _api.start_server
stop_server = _api.stop_server

DIST = Path(__file__).resolve().parents[2] / "orchestrator/src/physeme/web/static/dist"


@pytest.fixture(scope="module")
def sequence_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("sequence-root")


@pytest.fixture(scope="module")
def server(engine: Engine, sequence_root: Path) -> Iterator[str]:
    app = create_app(
        ApiSettings(data_roots=[sequence_root], progress_cache_s=0), engine=engine
    )
    # What the routes would read from PHYSEME_WEB_* at their first request.
    app.state.physeme_web = WebSettings(
        sequence_roots=[sequence_root], stream_poll_s=0.05, stream_keepalive_s=0.2
    )
    uvicorn_server, thread, url = start_server(app)
    yield url
    stop_server(uvicorn_server, thread)


@pytest.fixture
def viewer(server: str, sessions: sessionmaker[Session]) -> Iterator[httpx.Client]:
    with sessions.begin() as session:
        _, secret = create_token(
            session, name="dashboard-viewer", role=TokenRole.VIEWER
        )
    with httpx.Client(
        base_url=server, timeout=30, headers={"Authorization": f"Bearer {secret}"}
    ) as client:
        yield client


def test_page_redirect_and_auth(server: str, viewer: httpx.Client) -> None:
    with httpx.Client(base_url=server, timeout=30) as anonymous:
        root = anonymous.get("/", follow_redirects=False)
        assert root.status_code == 307 and root.headers["location"] == "/ui/"
        page = anonymous.get("/ui/")
        if (DIST / "index.html").is_file():
            assert page.status_code == 200 and "dashboard.js" in page.text
        else:
            assert page.status_code == 503 and "npm" in page.json()["error"]["message"]
        for path in (
            "/v1/dashboard/sequences",
            "/v1/dashboard/jobs/1",
            "/v1/dashboard/jobs/1/events",
        ):
            refused = anonymous.get(path)
            assert refused.status_code == 401, path
            assert refused.json()["error"]["code"] == "unauthorized"
    assert viewer.get("/v1/dashboard/jobs/999").status_code == 404
    missing = viewer.get("/v1/dashboard/jobs/999/events")
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"
    # The stream is not in the OpenAPI document (it never ends for a running job).
    paths = viewer.get("/openapi.json").json()["paths"]
    assert "/v1/dashboard/jobs/{job_id}" in paths
    assert "/v1/dashboard/jobs/{job_id}/events" not in paths


def _events(response: httpx.Response) -> Iterator[tuple[str, str]]:
    """(event, data) pairs of a text/event-stream response; comments as (':', text)."""
    name, data = "message", []
    for line in response.iter_lines():
        if line.startswith(":"):
            yield ":", line[1:].strip()
        elif line.startswith("event:"):
            name = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())
        elif line == "" and data:
            yield name, "\n".join(data)
            name, data = "message", []


def _frames(job_id: int, take_id: int, frames: range, shard_id: int) -> list[FrameRow]:
    return [
        FrameRow(
            job_id=job_id,
            take_id=take_id,
            frame=f,
            status=FrameStatus.FAILED if f == 3 else FrameStatus.CONVERGED,
            activations=[0.1, 0.2, 0.3, 0.4],
            jaw=[0.0, 0.0, 0.0],
            head_pose=None,
            marker_rms_mm=None if f == 3 else 0.1 * f,
            marker_max_mm=None if f == 3 else 0.2 * f,
            lm_iterations=3,
            newton_iterations=9,
            seconds=0.01,
            shard_id=shard_id,
        )
        for f in frames
    ]


def test_the_live_stream_sends_each_change_and_ends_with_the_job(
    viewer: httpx.Client, sessions: sessionmaker[Session]
) -> None:
    seeded = seed_catalog(sessions, frames=(10,))
    take_id = seeded.take_ids[0]
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="live",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=[take_id],
            capture_id=seeded.capture_id,
        )
        job_id = job.id

    def advance() -> None:
        time.sleep(0.4)
        with sessions.begin() as session:
            job = get_job(session, job_id, for_update=True)
            create_shards(session, job, [PlannedShard(0, take_id, 0, 0, 10, 10.0)])
            transition(job, JobState.RUNNING)
            (shard,) = list_shards(session, job_id)
            shard.state = ShardState.RUNNING
            shard.worker_id = "host:1:abc/1"
            shard.attempts = 1
            shard.heartbeat_at = utc_now()
        time.sleep(0.4)
        with sessions.begin() as session:
            (shard,) = list_shards(session, job_id)
            upsert_frame_results(session, _frames(job_id, take_id, range(5), shard.id))
            shard.last_committed_frame = 4
        time.sleep(0.4)
        with sessions.begin() as session:
            (shard,) = list_shards(session, job_id)
            upsert_frame_results(
                session, _frames(job_id, take_id, range(5, 10), shard.id)
            )
            shard.last_committed_frame = 9
            shard.state = ShardState.COMPLETED
            transition(get_job(session, job_id, for_update=True), JobState.COMPLETED)

    mover = threading.Thread(target=advance)
    snapshots: list[dict[str, Any]] = []
    names: list[str] = []
    started = time.monotonic()
    with viewer.stream("GET", f"/v1/dashboard/jobs/{job_id}/events") as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        assert response.headers["cache-control"] == "no-store"
        mover.start()
        for name, data in _events(response):
            names.append(name)
            if name == "snapshot":
                snapshots.append(json.loads(data))
            assert time.monotonic() - started < 30, "the stream did not end"
    mover.join()
    assert names[-1] == "end" and json.loads(data)["state"] == "completed"
    assert ":" in names, "silences are filled with keep-alive comments"
    states = [s["job"]["state"] for s in snapshots]
    done = [s["job"]["frames_done"] for s in snapshots]
    assert states[0] == "pending" and states[-1] == "completed"
    assert done == sorted(done) and done[0] == 0 and done[-1] == 9  # frame 3 failed
    assert 4 in done, "the half-way commit was sent"
    assert len(
        {
            json.dumps([s["job"]["state"], s["job"]["frames_done"], s["shards"]])
            for s in snapshots
        }
    ) == len(snapshots), "a snapshot is sent only when something changed"
    running = next(s for s in snapshots if s["job"]["state"] == "running")
    assert running["shards"][0]["state"] == "running"
    assert running["workers"] == [
        {
            **running["workers"][0],
            "worker_id": "host:1:abc/1",
            "status": "healthy",
            "running_shards": 1,
        }
    ]
    last = snapshots[-1]
    assert last["job"]["frames_failed"] == 1 and last["job"]["frames_total"] == 10
    assert last["shards"][0]["frames_committed"] == 10
    assert (
        last["workers"][0]["status"] == "idle"
        and last["workers"][0]["finished_shards"] == 1
    )
    assert last["job"]["residual"]["max"] == pytest.approx(0.9)
    # A finished job's stream: one snapshot, then the end, at once.
    with viewer.stream("GET", f"/v1/dashboard/jobs/{job_id}/events") as response:
        again = [name for name, _ in _events(response)]
    assert again == ["snapshot", "end"]
    snapshot = viewer.get(f"/v1/dashboard/jobs/{job_id}").json()
    assert snapshot["job"]["state"] == "completed" and len(snapshot["shards"]) == 1


def _shard(
    state: ShardState, worker: str | None, beat_s_ago: float | None, **extra: Any
) -> ShardPublic:
    now = utc_now()
    return ShardPublic(
        id=extra.get("id", 1),
        position=0,
        take_id=1,
        take="t",
        solve_start=0,
        commit_start=0,
        end=10,
        state=state,
        attempts=extra.get("attempts", 1),
        frames_committed=0,
        worker_id=worker,
        heartbeat_at=None
        if beat_s_ago is None
        else now - timedelta(seconds=beat_s_ago),
        error=extra.get("error"),
    )


def test_worker_health() -> None:
    now = utc_now()
    shards = [
        _shard(ShardState.RUNNING, "a", 5),
        _shard(ShardState.COMPLETED, "a", 50),
        _shard(ShardState.RUNNING, "b", 45),
        _shard(ShardState.RUNNING, "c", None),
        _shard(ShardState.PENDING, "d", 100, attempts=2, error="worker died"),
        _shard(ShardState.PENDING, None, None),
    ]
    workers = {w.worker_id: w for w in worker_health(shards, now=now, stale_s=30)}
    assert set(workers) == {"a", "b", "c", "d"}
    assert workers["a"].status == "healthy" and workers["a"].finished_shards == 1
    assert workers["a"].heartbeat_age_s == pytest.approx(5, abs=1)
    assert workers["b"].status == "stale"
    assert workers["c"].status == "stale", "running without any heartbeat"
    assert workers["d"].status == "idle" and workers["d"].failed_attempts == 1


def _write_tiny_sequence(folder: Path, frames: int = 3) -> np.ndarray:
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    rest = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float) * 1e-2
    positions = np.stack([rest + [0, 0, 1e-3 * f] for f in range(frames)])
    activations = np.linspace(0, 1, frames * 2).reshape(frames, 2)
    write_sequence(
        folder, triangles=triangles, positions_m=positions, activations=activations,
        muscles=["m0", "m1"], rate_hz=30.0,
    )  # fmt: skip
    return positions


def test_sequences_listing_manifest_and_arrays(
    viewer: httpx.Client, sequence_root: Path
) -> None:
    positions = _write_tiny_sequence(sequence_root / "takes" / "good-one")
    broken = sequence_root / "broken"
    _write_tiny_sequence(broken)
    (broken / "positions.f32").write_bytes(b"\0" * 12)
    (sequence_root / "bad name!").mkdir(exist_ok=True)
    (sequence_root / "bad name!" / "sequence.json").write_text("{}")

    listed = viewer.get("/v1/dashboard/sequences").json()
    assert [item["id"] for item in listed["items"]] == ["0/takes/good-one"]
    problems = "\n".join(listed["problems"])
    assert "positions.f32: 12 bytes" in problems and "bad name!" in problems
    item = listed["items"][0]
    assert (item["frame_count"], item["vertex_count"], item["triangle_count"]) == (
        3,
        4,
        2,
    )
    assert item["duration_s"] == pytest.approx(0.1)

    manifest = viewer.get(
        "/v1/dashboard/sequence", params={"id": "0/takes/good-one"}
    ).json()
    assert manifest["muscles"] == ["m0", "m1"] and manifest["up"] == [0.0, 1.0, 0.0]
    raw = viewer.get(manifest["files"]["positions"])
    assert (
        raw.status_code == 200
        and raw.headers["content-type"] == "application/octet-stream"
    )
    got = np.frombuffer(raw.content, dtype="<f4").reshape(3, 4, 3)
    assert np.allclose(got, positions, atol=1e-7)
    tri = np.frombuffer(viewer.get(manifest["files"]["triangles"]).content, dtype="<u4")
    assert tri.tolist() == [0, 1, 2, 0, 2, 3]

    assert (
        viewer.get("/v1/dashboard/sequence", params={"id": "0/broken"}).status_code
        == 422
    )
    assert (
        viewer.get("/v1/dashboard/sequence", params={"id": "0/nope"}).status_code == 404
    )
    assert (
        viewer.get("/v1/dashboard/sequence", params={"id": "0/../../etc"}).status_code
        == 422
    )
    # Ids are looked up among the folders found, never joined onto a path.
    assert (
        viewer.get(
            "/v1/dashboard/sequence", params={"id": "0/takes/../broken"}
        ).status_code
        == 404
    )
    assert (
        viewer.get("/v1/dashboard/sequence", params={"id": "/etc/passwd"}).status_code
        == 422
    )
    other = viewer.get(
        "/v1/dashboard/sequence/files/sequence.json", params={"id": "0/takes/good-one"}
    )
    assert other.status_code == 404


def test_physeme_curves_of_the_current_set(
    viewer: httpx.Client, sessions: sessionmaker[Session]
) -> None:
    from physeme.physemes import extract_physemes
    from physeme.physemes.synthetic import synthetic_take
    from physeme.store.physemes import (
        SetValidation,
        build_set,
        switch_current,
        validate_set,
    )

    assert viewer.get("/v1/dashboard/physemes/aa/curves").status_code == 404
    take, timeline = synthetic_take(
        "word",
        [("pau", 0.1), ("s", 0.1), ("iy", 0.15), ("s", 0.1), ("pau", 0.1)],
        muscles=3,
        seed=1,
    )
    physemes = extract_physemes(take, timeline).physemes
    with sessions.begin() as session:
        built = build_set(session, physemes, input_hash="c" * 64, source="test")
        validate_set(session, built.id, SetValidation(max_out_of_bounds_fraction=1.0))
        switch_current(session, built.id)
        version = built.version
    curves = viewer.get("/v1/dashboard/physemes/s/curves", params={"limit": 1}).json()
    expected = [p for p in physemes if p.label == "s"]
    assert curves["set_version"] == version and curves["label"] == "s"
    assert curves["count"] == len(expected) == 2 and len(curves["items"]) == 1
    first = curves["items"][0]
    activations = np.asarray(first["activations"])
    assert activations.shape == np.asarray(expected[0].activations).shape
    assert np.allclose(activations, expected[0].activations, atol=1e-5)
    assert viewer.get("/v1/dashboard/physemes/zz/curves").status_code == 404
    assert viewer.get("/v1/dashboard/physemes/a%20b/curves").status_code == 422
