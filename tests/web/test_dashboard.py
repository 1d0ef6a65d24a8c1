"""The dashboard in a real browser, against a real ``physeme serve`` and a real job.

Debian's chromium (headless, WebGL through SwiftShader) is driven by ``playwright-core``
from ``tests/web/dashboard.mjs``. The job is submitted with ``physeme jobs submit`` and
solved by ``physeme run`` (real ``physeme-worker`` processes on the tiny face model); the
runner starts only once the page shows the pending job, so the page must show the
progress advance on its own (server-sent events). Then the residual plot must hold every
frame, and the 3D viewer must play a forward-simulated skin sequence: frames advance, the
mesh covers the canvas and looks different at the peak of the activation. Screenshots go
to the test's tmp dir and to ``out/screenshots/``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _load_fixtures() -> Any:
    # Under --import-mode=importlib a test cannot import its conftest as a package module.
    name = "physeme_tests_web_fixtures"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).with_name("conftest.py")
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


_fixtures = _load_fixtures()
CHROMIUM: Path = _fixtures.CHROMIUM
PHYSEME: Path = _fixtures.PHYSEME
SCREENSHOTS: Path = _fixtures.SCREENSHOTS
SEQUENCE_FRAMES: int = _fixtures.SEQUENCE_FRAMES
WATCHED_FRAMES: int = _fixtures.WATCHED_FRAMES
WEB_PROJECT: Path = _fixtures.WEB_PROJECT
Served = _fixtures.Served
physeme = _fixtures.physeme

SCRIPT = Path(__file__).with_name("dashboard.mjs")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Frame of the sequence's largest activation (its signal is sin²(πt), peak mid-way).
PEAK_FRAME = int(
    np.argmax(np.sin(np.pi * np.arange(SEQUENCE_FRAMES) / (SEQUENCE_FRAMES - 1)))
)


def _submit(served: Served) -> int:
    submitted = json.loads(
        physeme(
            "jobs",
            "submit",
            "--server",
            served.url,
            "--token",
            served.token,
            "--model",
            str(served.model_id),
            "--capture",
            str(served.capture_id),
            "--option",
            "shard_count=2",
            "--option",
            "burn_in_frames=2",
            "--idempotency-key",
            "dashboard-watched",
            "--output",
            "json",
        )
    )
    return int(submitted["job"]["id"])


def _drive(served: Served, job_id: int, screenshots: list[Path]) -> dict[str, Any]:
    """Runs the browser script; starts ``physeme run`` when the page is ready."""
    node = shutil.which("node")
    assert node is not None
    config = {
        "url": served.url,
        "token": served.token,
        "jobId": job_id,
        "screenshots": [str(p) for p in screenshots],
        "chromium": str(CHROMIUM),
        "webProject": str(WEB_PROJECT),
        "jobTimeoutMs": 240_000,
        "peakFrame": PEAK_FRAME,
    }
    browser = subprocess.Popen(
        [node, str(SCRIPT), json.dumps(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    runner: subprocess.Popen[str] | None = None
    result: dict[str, Any] | None = None
    try:
        assert browser.stdout is not None
        for line in browser.stdout:
            message = json.loads(line)
            if message["event"] == "ready":
                runner = subprocess.Popen(
                    [
                        str(PHYSEME),
                        "run",
                        str(job_id),
                        "--workers",
                        "2",
                        "--output",
                        "json",
                    ],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                    env={**os.environ, **served.env},
                )
            elif message["event"] == "done":
                result = message
        browser.wait(timeout=60)
    finally:
        if browser.poll() is None:
            browser.kill()
        if runner is not None:
            out, err = runner.communicate(timeout=240)
            assert runner.returncode == 0, f"physeme run failed: {err}"
            assert json.loads(out)["state"] == "completed"
    assert result is not None, browser.stderr.read() if browser.stderr else "no result"
    return result


def test_dashboard_follows_a_real_job_and_the_viewer_plays(
    dashboard_served: Served, tmp_path: Path
) -> None:
    job_id = _submit(dashboard_served)
    result = _drive(dashboard_served, job_id, [tmp_path / "screenshots", SCREENSHOTS])
    assert "error" not in result, result["error"]
    assert result["pageErrors"] == [] and result["console"] == [], result
    # The only refused requests: the bad token's sign-in, and /v1/physemes where the
    # server has no physeme listing.
    expected = {"401 /v1/jobs", "404 /v1/physemes"}
    assert set(result["failedRequests"]) <= expected, result["failedRequests"]
    assert result["foreignRequests"] == [], "the page fetched something from elsewhere"

    # Sign-in: a bad token is refused with the service's message.
    assert result["loginShown"] is True
    assert "invalid or revoked" in result["badTokenMessage"]

    # Live progress: seen pending at 0, then advancing on its own, to every frame.
    assert result["initialState"] == "pending"
    assert result["finalState"] == "completed"
    seen = result["seen"]
    assert seen[0] == 0 and seen[-1] == WATCHED_FRAMES
    assert seen == sorted(seen) and len(set(seen)) == len(seen)
    assert any(0 < v < WATCHED_FRAMES for v in seen), seen
    assert result["screenshots"]["running"], "no snapshot caught the job mid-run"
    assert "running" in result["midRunShards"]
    assert "healthy" in result["midRunWorkers"]
    assert result["streamLabel"] == "finished"
    assert result["progressText"].startswith(
        f"{WATCHED_FRAMES} / {WATCHED_FRAMES} frames"
    )
    assert result["shardStates"] == ["completed", "completed"]
    assert result["residualText"].startswith("mean ")

    # The residual plot: every frame, rms and max per frame.
    assert result["plotFrames"] == WATCHED_FRAMES
    assert result["plotPoints"] == 2 * WATCHED_FRAMES

    # The physeme store: the listing is shown, or its absence said (GET /v1/physemes).
    assert result["physemeState"] in {"ok", "absent"}, result["physemeText"]
    if result["physemeState"] == "ok":  # the server lists the store: its phones show
        assert "s" in result["phoneRows"] and result["curvePlots"] >= 1
    else:
        assert "no physeme store listing" in result["physemeText"]

    # The viewer: loaded, drawn, playing, different at the activation's peak.
    assert result["frameCount"] == SEQUENCE_FRAMES
    assert result["curvePoints"] == 2 * SEQUENCE_FRAMES  # two muscles, every frame
    assert result["meshCoverage"] > 0.05, result["meshCoverage"]
    assert len(result["playedFrames"]) >= 10, result["playedFrames"]
    assert result["rendersWhilePlaying"] >= 10
    assert result["playingAfterPause"] == "false"
    assert result["scrubbedFrame"] == PEAK_FRAME
    assert result["restVsRestDifference"] < 0.5
    assert result["peakVsRestDifference"] > 5 * max(result["restVsRestDifference"], 0.2)

    for name in ("dashboard-running.png", "dashboard.png", "viewer.png"):
        for folder in (tmp_path / "screenshots", SCREENSHOTS):
            data = (folder / name).read_bytes()
            assert data.startswith(PNG_MAGIC) and len(data) > 10_000, folder / name
