"""Benchmark: latency of ``GET /v1/jobs/{id}`` (the status a watcher polls) under load.

Not a test (pytest does not collect it). It makes a fresh SQLite database (or uses
``--store-url``), seeds a face model, a capture and one running job with committed
frames, starts ``physeme serve`` on loopback in a subprocess, and has ``--clients``
threads each send ``--requests`` requests (keep-alive, one connection per thread) at
once. It prints a table and writes the numbers as JSON::

    .venv/bin/python tests/api/bench_status.py --clients 50 --requests 40 \\
        --output bench_status.json

Latencies are per request as the client sees them (send to last byte), in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from physeme.jobs import FrameStatus, JobState, plan_shards, transition
from physeme.store import (
    FrameRow,
    TakeSpec,
    TokenRole,
    create_job,
    create_shards,
    create_token,
    make_engine,
    make_session_factory,
    register_capture,
    register_model,
    upgrade_to_head,
    upsert_frame_results,
)
from rich.console import Console
from rich.table import Table

PHYSEME = Path(sys.executable).parent / "physeme"


def seed(url: str, frames: int) -> tuple[int, str]:
    """Creates a running job with ``frames`` committed frames; returns (job id, token)."""
    engine = make_engine(url)
    upgrade_to_head(engine)
    with make_session_factory(engine).begin() as session:
        model, _ = register_model(
            session,
            name="bench",
            content_hash="b" * 64,
            path="/bench/model.pb",
            node_count=20_000,
            element_count=90_000,
            muscle_count=42,
            marker_count=250,
        )
        capture, _ = register_capture(
            session,
            name="bench",
            content_hash="c" * 64,
            path="/bench/capture",
            takes=[
                TakeSpec("take-0", "d" * 64, "/bench/take-0", 2 * frames, 120.0, 250)
            ],
        )
        take = capture.takes[0]
        job, _ = create_job(
            session,
            idempotency_key=f"bench-{time.time_ns()}",
            kind="inverse",
            model_id=model.id,
            take_ids=[take.id],
            capture_id=capture.id,
        )
        create_shards(
            session, job, plan_shards({take.id: take.frame_count}, shard_count=8)
        )
        transition(job, JobState.RUNNING)
        rng = np.random.default_rng(0)
        upsert_frame_results(
            session,
            [
                FrameRow(
                    job_id=job.id,
                    take_id=take.id,
                    frame=f,
                    status=FrameStatus.CONVERGED,
                    activations=rng.random(42),
                    jaw=np.zeros(3),
                    head_pose=None,
                    marker_rms_mm=float(rng.uniform(0.2, 1.5)),
                    marker_max_mm=float(rng.uniform(1.5, 4.0)),
                    lm_iterations=4,
                    newton_iterations=20,
                    seconds=0.8,
                )
                for f in range(frames)
            ],
        )
        _, token = create_token(session, name="bench", role=TokenRole.VIEWER)
        job_id = job.id
    engine.dispose()
    return job_id, token


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def wait_healthy(
    base: str, server: subprocess.Popen[str], timeout: float = 30.0
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"physeme serve exited: {server.communicate()[1]}")
        try:
            if httpx.get(f"{base}/healthz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise SystemExit("physeme serve did not become healthy")


def hammer(
    base: str, path: str, token: str, clients: int, requests: int
) -> dict[str, Any]:
    """Runs the load; returns latencies (ms), errors and wall time."""
    latencies: list[list[float]] = [[] for _ in range(clients)]
    errors: list[str] = []
    barrier = threading.Barrier(clients + 1)

    def client(index: int) -> None:
        with httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60
        ) as http:
            http.get(path)  # warm: connect and first request outside the timing
            barrier.wait()
            for _ in range(requests):
                start = time.perf_counter()
                try:
                    response = http.get(path)
                    response.read()
                    ok = response.status_code == 200
                except httpx.HTTPError as error:
                    ok, response = False, None
                    errors.append(repr(error))
                latencies[index].append((time.perf_counter() - start) * 1e3)
                if not ok and response is not None:
                    errors.append(f"HTTP {response.status_code}")

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for thread in threads:
        thread.start()
    barrier.wait()
    start = time.perf_counter()
    for thread in threads:
        thread.join()
    wall = time.perf_counter() - start
    flat = [x for per in latencies for x in per]
    return {"latencies_ms": flat, "errors": errors, "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--requests", type=int, default=40, help="per client")
    parser.add_argument(
        "--frames", type=int, default=2000, help="committed frames of the job"
    )
    parser.add_argument(
        "--store-url", help="database URL (default: a fresh SQLite file)"
    )
    parser.add_argument(
        "--progress-cache-s",
        type=float,
        default=1.0,
        help="the server's PHYSEME_API_PROGRESS_CACHE_S (0: no progress cache)",
    )
    parser.add_argument("--output", type=Path, default=Path("bench_status.json"))
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="physeme-bench-") as scratch:
        url = args.store_url or f"sqlite:///{Path(scratch) / 'bench.db'}"
        job_id, token = seed(url, args.frames)
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        server = subprocess.Popen(
            [str(PHYSEME), "serve", "--port", str(port), "--store-url", url],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={
                **os.environ,
                "PHYSEME_API_DATA_ROOTS": scratch,
                "PHYSEME_API_PROGRESS_CACHE_S": str(args.progress_cache_s),
            },
        )
        try:
            wait_healthy(base, server)
            run = hammer(base, f"/v1/jobs/{job_id}", token, args.clients, args.requests)
        finally:
            server.terminate()
            server.communicate(timeout=20)

    values = np.array(run["latencies_ms"])
    total = len(values)
    result = {
        "endpoint": "GET /v1/jobs/{id}",
        "backend": url.split(":", 1)[0],
        "clients": args.clients,
        "requests_per_client": args.requests,
        "requests": total,
        "errors": len(run["errors"]),
        "frames_in_job": args.frames,
        "progress_cache_s": args.progress_cache_s,
        "wall_s": round(run["wall_s"], 3),
        "throughput_rps": round(total / run["wall_s"], 1),
        "latency_ms": {
            "p50": round(float(np.percentile(values, 50)), 2),
            "p90": round(float(np.percentile(values, 90)), 2),
            "p99": round(float(np.percentile(values, 99)), 2),
            "max": round(float(values.max()), 2),
            "mean": round(statistics.fmean(values), 2),
        },
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "server": "physeme serve (uvicorn, 1 process) on 127.0.0.1",
    }
    table = Table(
        title=f"GET /v1/jobs/{{id}}: {args.clients} clients x {args.requests} requests, "
        f"progress cache {args.progress_cache_s:g} s"
    )
    for column in (
        "backend",
        "requests",
        "errors",
        "req/s",
        "p50 ms",
        "p90 ms",
        "p99 ms",
        "max ms",
    ):
        table.add_column(column, justify="right")
    latency = result["latency_ms"]
    table.add_row(
        str(result["backend"]),
        str(total),
        str(result["errors"]),
        f"{result['throughput_rps']:.0f}",
        f"{latency['p50']:.1f}",
        f"{latency['p90']:.1f}",
        f"{latency['p99']:.1f}",
        f"{latency['max']:.1f}",
    )
    Console().print(table)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.output}")
    if run["errors"]:
        print("first errors:", run["errors"][:5])


if __name__ == "__main__":
    main()
