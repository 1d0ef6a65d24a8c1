"""The CLI of the service: `physeme jobs ...` over HTTP, `physeme token ...`, `physeme serve`."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from physeme.api.client import ApiClientError
from physeme.cli.jobs import JobNotCompletedError, NoTokenError
from physeme.cli.main import app
from physeme.jobs import JobState, transition
from physeme.store import (
    create_job,
    get_job,
    make_engine,
    make_session_factory,
    upgrade_to_head,
    verify_token,
)
from sqlalchemy.orm import Session, sessionmaker
from typer.testing import CliRunner

PHYSEME = Path(sys.executable).parent / "physeme"


def cli(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


def jobs_cli(live: Any, token: str, *args: str) -> Any:
    return cli("jobs", args[0], *args[1:], "--server", live.url, "--token", token)


def test_token_create_list_revoke(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'ops.db'}"
    created = cli(
        "token", "create", "ci-bot", "--role", "submitter", "--store-url", url
    )
    assert created.exit_code == 0, created.output
    secret = created.stdout.strip()
    assert secret.startswith("phy_") and "\n" not in secret
    assert "only copy" in created.stderr
    as_json = cli(
        "token", "create", "viewer-bot", "--store-url", url, "--output", "json"
    )
    second = json.loads(as_json.stdout)
    assert second["role"] == "viewer" and second["token"].startswith("phy_")
    listed = json.loads(
        cli("token", "list", "--store-url", url, "--output", "json").stdout
    )
    assert [(t["name"], t["role"]) for t in listed] == [
        ("ci-bot", "submitter"),
        ("viewer-bot", "viewer"),
    ]
    assert "token" not in listed[0]  # no secrets anywhere after creation
    table = cli("token", "list", "--store-url", url)
    assert "ci-bot" in table.stdout and secret not in table.stdout
    revoked = cli("token", "revoke", str(listed[0]["id"]), "--store-url", url)
    assert revoked.exit_code == 0 and "revoked" in revoked.stdout
    assert [
        t["name"]
        for t in json.loads(
            cli("token", "list", "--store-url", url, "--output", "json").stdout
        )
    ] == ["viewer-bot"]
    everything = json.loads(
        cli("token", "list", "--all", "--store-url", url, "--output", "json").stdout
    )
    assert everything[0]["revoked_at"] is not None
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        assert verify_token(session, secret) is None
        assert verify_token(session, second["token"]) is not None
    engine.dispose()
    missing = cli("token", "revoke", "999", "--store-url", url)
    assert missing.exit_code != 0 and "not found" in str(missing.exception)
    bad_role = cli("token", "create", "x", "--role", "emperor", "--store-url", url)
    assert bad_role.exit_code == 2


def test_jobs_submit_list_show_cancel(live: Any, tokens: Any, seeded: Any) -> None:
    submit_args = [
        "submit",
        "--model",
        str(seeded.model_id),
        "--capture",
        str(seeded.capture_id),
        "--take",
        "take-0",
        "--option",
        "temporal_weight=0.3",
        "--option",
        "output_dir=runs/cli",
        "--idempotency-key",
        "cli-1",
        "--output",
        "json",
    ]
    first = jobs_cli(live, tokens.submitter, *submit_args)
    assert first.exit_code == 0, first.output
    submitted = json.loads(first.stdout)
    assert submitted["created"] is True
    job = submitted["job"]
    assert job["options"]["temporal_weight"] == 0.3
    assert [t["name"] for t in job["takes"]] == ["take-0"]
    again = json.loads(jobs_cli(live, tokens.submitter, *submit_args).stdout)
    assert again["created"] is False and again["job"]["id"] == job["id"]
    by_hash = jobs_cli(
        live,
        tokens.submitter,
        "submit",
        "--model",
        "a" * 64,
        "--capture",
        str(seeded.capture_id),
    )
    assert by_hash.exit_code == 0 and "submitted job" in by_hash.stdout

    listed = json.loads(
        jobs_cli(live, tokens.viewer, "list", "--output", "json").stdout
    )
    assert len(listed["items"]) == 2
    one_page = jobs_cli(live, tokens.viewer, "list", "--limit", "1")
    assert "more: --cursor" in one_page.stdout
    pending = jobs_cli(
        live, tokens.viewer, "list", "--state", "pending", "--output", "json"
    )
    assert len(json.loads(pending.stdout)["items"]) == 2

    shown = jobs_cli(live, tokens.viewer, "show", str(job["id"]))
    assert shown.exit_code == 0 and f"job {job['id']}" in shown.stdout
    assert "not planned yet" in shown.stdout
    cancelled = jobs_cli(
        live, tokens.submitter, "cancel", str(job["id"]), "--output", "json"
    )
    assert json.loads(cancelled.stdout)["state"] == "cancelled"
    twice = jobs_cli(live, tokens.submitter, "cancel", str(job["id"]))
    assert twice.exit_code != 0
    assert (
        isinstance(twice.exception, ApiClientError)
        and twice.exception.code == "job_terminal"
    )
    refused = jobs_cli(live, tokens.viewer, "cancel", str(job["id"]))
    assert (
        isinstance(refused.exception, ApiClientError)
        and refused.exception.status == 403
    )
    no_token = cli("jobs", "list", "--server", live.url)
    assert isinstance(no_token.exception, NoTokenError)


def test_jobs_show_watch_polls_until_the_job_ends(
    live: Any, tokens: Any, seeded: Any, sessions: sessionmaker[Session]
) -> None:
    with sessions.begin() as session:
        done, _ = create_job(
            session,
            idempotency_key="w1",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
            capture_id=seeded.capture_id,
        )
        gone, _ = create_job(
            session,
            idempotency_key="w2",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
            capture_id=seeded.capture_id,
        )
        ids = (done.id, gone.id)

    def finish_later() -> None:
        time.sleep(0.3)
        with sessions.begin() as session:
            transition(get_job(session, ids[0]), JobState.RUNNING)
        time.sleep(0.2)
        with sessions.begin() as session:
            transition(get_job(session, ids[0]), JobState.COMPLETED)
            transition(
                get_job(session, ids[1]), JobState.CANCELLED, reason="stopped by test"
            )

    worker = threading.Thread(target=finish_later)
    worker.start()
    watched = jobs_cli(
        live,
        tokens.viewer,
        "show",
        str(ids[0]),
        "--watch",
        "--interval",
        "0.05",
        "--output",
        "json",
    )
    worker.join()
    assert watched.exit_code == 0, watched.output
    assert json.loads(watched.stdout)["state"] == "completed"
    ended = jobs_cli(
        live, tokens.viewer, "show", str(ids[1]), "--watch", "--interval", "0.05"
    )
    assert isinstance(ended.exception, JobNotCompletedError)
    assert "cancelled" in str(ended.exception) and "stopped by test" in str(
        ended.exception
    )


@pytest.mark.parametrize("engine", ["sqlite"], indirect=True)
def test_errors_are_one_line_and_a_nonzero_exit(live: Any) -> None:
    bad = subprocess.run(
        [
            str(PHYSEME),
            "jobs",
            "show",
            "1",
            "--server",
            live.url,
            "--token",
            "phy_1_nope",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 1
    assert "401 unauthorized" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        closed_port = probe.getsockname()[1]
    unreachable = cli(
        "jobs",
        "list",
        "--server",
        f"http://127.0.0.1:{closed_port}",
        "--token",
        "phy_1_x",
    )
    assert isinstance(unreachable.exception, ApiClientError)
    assert unreachable.exception.code == "unreachable"
    assert "cannot reach the server" in str(unreachable.exception)


@pytest.mark.parametrize("engine", ["sqlite"], indirect=True)
def test_serve_migrates_marks_interrupted_jobs_and_answers(
    tmp_path: Path, sessions: sessionmaker[Session], seeded: Any
) -> None:
    database = tmp_path / "served.db"
    url = f"sqlite:///{database}"
    engine = make_engine(url)
    upgrade_to_head(engine)
    # Copy the seeded catalog over by submitting against a fresh database of its own.
    from physeme.store import TakeSpec, register_capture, register_model

    fresh = make_session_factory(engine)
    with fresh.begin() as session:
        model, _ = register_model(
            session,
            name="m",
            content_hash="c" * 64,
            path="/m",
            node_count=1,
            element_count=1,
            muscle_count=1,
            marker_count=1,
        )
        capture, _ = register_capture(
            session,
            name="c",
            content_hash="d" * 64,
            path="/c",
            takes=[TakeSpec("t", "e" * 64, "/c/t", 10, 120.0, 1)],
        )
        job, _ = create_job(
            session,
            idempotency_key="left-running",
            kind="inverse",
            model_id=model.id,
            take_ids=[capture.takes[0].id],
            capture_id=capture.id,
        )
        transition(job, JobState.RUNNING)
        job_id = job.id
    engine.dispose()
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = subprocess.Popen(
        [
            str(PHYSEME),
            "serve",
            "--port",
            str(port),
            "--store-url",
            url,
            "--log-level",
            "warning",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PHYSEME_API_DATA_ROOTS": str(tmp_path)},
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2)
                break
            except httpx.TransportError:
                assert server.poll() is None, server.communicate()
                assert time.monotonic() < deadline, "physeme serve did not come up"
                time.sleep(0.1)
        assert health.status_code == 200 and health.json()["status"] == "ok"
    finally:
        server.terminate()
        _, stderr = server.communicate(timeout=20)
    assert f"1 interrupted job(s) marked crashed: {job_id}" in stderr
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        assert get_job(session, job_id).state is JobState.CRASHED
    engine.dispose()
