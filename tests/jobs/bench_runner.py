"""Benchmark of the job loop with the local executor (not a test): throughput and overhead.

Builds the tiny model of ``tests/jobs/conftest.py``, forward-simulates a take, and runs the
same inverse job with 1 and with 2 local workers on a fresh SQLite store. Reports:

* frames per second (committed frames / wall time of ``run_job``, start-up included) and
  the scaling efficiency fps(2) / (2 · fps(1));
* orchestration overhead per frame, two ways:
  - steady state: within a shard, the time between two consecutive commits minus the
    second frame's solve time as the worker reports it (IPC, decoding, the commit
    transaction) — median and p90, in ms;
  - end to end: wall time × workers / frames − mean solve time, ms (includes worker
    start-up, model loading, burn-in frames and the tail where one worker idles).

Usage::

    .venv/bin/python tests/jobs/bench_runner.py [--frames 120] [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from physeme.jobs.executors import LocalExecutor
from physeme.jobs.runner import JobRunner, RunnerSettings
from physeme.jobs.states import JobState
from physeme.settings import WorkerSettings
from physeme.store import (
    StoreSettings,
    make_engine,
    make_session_factory,
    upgrade_to_head,
)
from physeme.store.models import FrameResult
from sqlalchemy import select

HERE = Path(__file__).resolve().parent


def _helpers() -> Any:
    spec = importlib.util.spec_from_file_location(
        "physeme_bench_jobs", HERE / "conftest.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def run_once(
    helpers: Any, root: Path, model: Any, capture: Any, workers: int, threads: int
) -> dict[str, Any]:
    engine = make_engine(f"sqlite:///{root / f'bench-{workers}.db'}", StoreSettings())
    upgrade_to_head(engine)
    sessions = make_session_factory(engine)
    options = {"shard_count": 2 * workers, "burn_in_frames": 3}
    job_id = helpers.submit_job(sessions, model, capture, f"bench-{workers}", options)
    with LocalExecutor(workers, WorkerSettings(threads=threads)) as executor:
        runner = JobRunner(sessions, executor, RunnerSettings(poll_s=0.05))
        started = time.perf_counter()
        state = runner.run_job(job_id)
        wall = time.perf_counter() - started
    assert state is JobState.COMPLETED, state
    with sessions() as session:
        rows = list(
            session.scalars(
                select(FrameResult)
                .where(FrameResult.job_id == job_id)
                .order_by(FrameResult.shard_id, FrameResult.frame)
            )
        )
    engine.dispose()
    frames = len(rows)
    solve = np.array([r.seconds for r in rows])
    gaps = []
    for previous, current in itertools.pairwise(rows):
        if (
            current.shard_id == previous.shard_id
            and current.frame == previous.frame + 1
        ):
            gap = (current.committed_at - previous.committed_at).total_seconds()
            gaps.append(gap - current.seconds)
    gaps_ms = np.array(gaps) * 1e3
    return {
        "workers": workers,
        "threads_per_worker": threads,
        "frames": frames,
        "wall_s": wall,
        "frames_per_second": frames / wall,
        "mean_solve_ms": float(solve.mean() * 1e3),
        "overhead_steady_median_ms": float(np.median(gaps_ms)),
        "overhead_steady_p90_ms": float(np.percentile(gaps_ms, 90)),
        "overhead_end_to_end_ms": float((wall * workers / frames - solve.mean()) * 1e3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument(
        "--threads", type=int, default=1, help="threads per worker process"
    )
    parser.add_argument("--json", type=Path, default=Path("out/bench_runner.json"))
    args = parser.parse_args()
    helpers = _helpers()
    with tempfile.TemporaryDirectory(prefix="physeme-bench-") as tmp:
        root = Path(tmp)
        model = helpers.build_tiny_model(root / "model")
        path, sha = helpers.synthesize_take(model, args.frames, root / "takes")
        capture = helpers.Capture(path=path, sha256=sha, frames=args.frames)
        runs = [
            run_once(helpers, root, model, capture, n, args.threads) for n in (1, 2)
        ]
    efficiency = runs[1]["frames_per_second"] / (2 * runs[0]["frames_per_second"])
    report = {
        "model": {
            "tets": model.tets,
            "nodes": model.nodes,
            "markers": len(model.marker_names),
        },
        "runs": runs,
        "scaling_efficiency": efficiency,
    }
    header = (
        f"{'workers':>7} {'frames':>6} {'wall s':>7} {'fps':>6} {'solve ms':>8} "
        f"{'ovh med ms':>10} {'ovh p90 ms':>10} {'ovh e2e ms':>10}"
    )
    print(
        f"tiny model: {model.tets} tets, {model.nodes} nodes, {len(model.marker_names)} markers"
    )
    print(header)
    for r in runs:
        print(
            f"{r['workers']:>7} {r['frames']:>6} {r['wall_s']:>7.2f} "
            f"{r['frames_per_second']:>6.2f} {r['mean_solve_ms']:>8.1f} "
            f"{r['overhead_steady_median_ms']:>10.2f} {r['overhead_steady_p90_ms']:>10.2f} "
            f"{r['overhead_end_to_end_ms']:>10.1f}"
        )
    print(f"scaling efficiency 2 workers: {efficiency:.2f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
