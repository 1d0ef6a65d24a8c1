"""The Ray executor on a real loopback cluster: a clean job, then a worker node killed mid-job.

The driver (this process) connects to the head, which has no CPUs; the two actors land
one per worker node. Killing node 1 with SIGKILL (raylet and every process of the node)
while both actors are mid-shard must cost nothing: the lost shard is retried on the
surviving actor from its last committed frame, every frame ends up stored exactly once,
and the results equal the clean run's. Then a job cancelled mid-shard stops within
seconds, with no frame written after.
"""

from __future__ import annotations

import importlib.util
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.jobs import JobState, ShardState, transition
from physeme.jobs.executors import RayExecutor
from physeme.jobs.runner import JobRunner, RunnerSettings
from physeme.store import cancel_shards, get_job, list_shards
from physeme.store.models import FrameResult
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

REPO_ROOT = Path(__file__).resolve().parents[2]


def _load(name: str, path: Path) -> Any:
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


_jobs = _load(
    "physeme_tests_jobs_helpers", REPO_ROOT / "tests" / "jobs" / "conftest.py"
)
TAKE_FRAMES: int = _jobs.TAKE_FRAMES
submit_job = _jobs.submit_job
truth_sequence = _jobs.truth_sequence
assert_same_as_reference = _jobs.assert_same_as_reference

FAST = RunnerSettings(poll_s=0.1, heartbeat_interval_s=1.0)


def _results(sessions: sessionmaker[Session], job_id: int) -> dict[str, np.ndarray]:
    with sessions() as session:
        rows = list(
            session.scalars(
                select(FrameResult)
                .where(FrameResult.job_id == job_id)
                .order_by(FrameResult.frame)
            )
        )
    return {
        "frame": np.array([r.frame for r in rows]),
        "activations": np.array([r.activations_array() for r in rows]),
        "jaw": np.array([r.jaw_array() for r in rows]),
        "rms": np.array([r.marker_rms_mm for r in rows], dtype=float),
    }


def _count(sessions: sessionmaker[Session], job_id: int) -> int:
    with sessions() as session:
        return int(
            session.scalar(
                select(func.count())
                .select_from(FrameResult)
                .where(FrameResult.job_id == job_id)
            )
            or 0
        )


@pytest.mark.slow
def test_ray_job_completes_when_a_worker_node_dies(
    ray_cluster: Any,
    sessions: sessionmaker[Session],
    tiny_model: Any,
    tiny_capture: Any,
) -> None:
    executor = RayExecutor(workers=2, address=ray_cluster.address)
    try:
        deadline = time.monotonic() + 90
        while executor.free_slots() < 2:
            assert time.monotonic() < deadline, "the Ray actors did not start"
            time.sleep(0.2)
        nodes = {a["node_id"] for a in executor.actors()}
        assert len(nodes) == 2, "the two actors should be on the two worker nodes"

        runner = JobRunner(sessions, executor, FAST)
        clean = submit_job(sessions, tiny_model, tiny_capture, "ray-clean")
        assert runner.run_job(clean) is JobState.COMPLETED
        reference = _results(sessions, clean)
        assert list(reference["frame"]) == list(range(TAKE_FRAMES))
        truth_a, _ = truth_sequence(TAKE_FRAMES)
        assert np.abs(reference["activations"] - truth_a).max() < 0.02
        assert np.nanmax(reference["rms"]) < 0.05

        job_id = submit_job(sessions, tiny_model, tiny_capture, "ray-node-lost")
        outcome: dict[str, Any] = {}
        thread = threading.Thread(
            target=lambda: outcome.update(state=runner.run_job(job_id)), daemon=True
        )
        thread.start()
        deadline = time.monotonic() + 60
        while _count(sessions, job_id) < 2:  # early: the tiny job takes seconds
            assert time.monotonic() < deadline, "no frames committed"
            time.sleep(0.05)
        ray_cluster.kill_node(1)
        thread.join(180)
        assert not thread.is_alive(), "the job did not finish after losing a node"
        assert outcome["state"] is JobState.COMPLETED

        res = _results(sessions, job_id)
        assert list(res["frame"]) == list(range(TAKE_FRAMES))  # each frame exactly once
        assert_same_as_reference(res, reference)
        with sessions() as session:
            shards = list_shards(session, job_id)
            assert all(s.state is ShardState.COMPLETED for s in shards)
            retried = [s for s in shards if s.attempts > 1]
            assert len(retried) == 1, [(s.attempts, s.error) for s in shards]
            assert "Ray actor" in (retried[0].error or "")
        assert len(executor.actors()) == 1  # the pool shrank to the surviving node

        # Cancelling a job whose shard runs on an actor stops it within seconds.
        cancelled = submit_job(sessions, tiny_model, tiny_capture, "ray-cancelled")
        thread = threading.Thread(
            target=lambda: outcome.update(cancelled=runner.run_job(cancelled)),
            daemon=True,
        )
        thread.start()
        deadline = time.monotonic() + 60
        while _count(sessions, cancelled) < 3:
            assert time.monotonic() < deadline, "no frames committed"
            time.sleep(0.05)
        with sessions.begin() as session:
            job = get_job(session, cancelled, for_update=True)
            transition(job, JobState.CANCELLED, reason="cancelled by the test")
            cancel_shards(session, cancelled)
        started = time.monotonic()
        thread.join(30)
        assert not thread.is_alive() and outcome["cancelled"] is JobState.CANCELLED
        assert time.monotonic() - started < 5
        written = _count(sessions, cancelled)
        assert written < TAKE_FRAMES
        time.sleep(1.0)
        assert _count(sessions, cancelled) == written
        assert executor.free_slots() == 1  # the actor is free for the next job
    finally:
        executor.close()
