"""Entry point of ``ray job submit``: run Physeme jobs on the Ray cluster it lands on.

Ray starts this script as the job's driver on the head node; it connects to that
cluster (``address="auto"``), creates one actor per worker slot (each owning a
``physeme-worker`` process), and drives the job loop against the store named by
``PHYSEME_STORE_URL`` (use PostgreSQL on a real cluster). The actors do not touch the
store: frame results stream back to this driver, which commits them.

    ray job submit --address http://HEAD:8265 \\
        --runtime-env-json '{"env_vars": {"PHYSEME_STORE_URL": "postgresql+psycopg://..."}}' \\
        -- python deploy/ray/submit_job.py --job-id 42 --workers 64

Without ``--job-id`` it serves: runs every pending or crashed job, one after another,
until the Ray job is stopped (``ray job stop``). Exit status: 0 when the job (or the
service) ended cleanly, 1 when the job failed or was cancelled.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from physeme.jobs.executors import RayExecutor
from physeme.jobs.runner import JobRunner
from physeme.jobs.states import JobState
from physeme.store import make_engine, make_session_factory, upgrade_to_head

log = logging.getLogger("physeme.submit_job")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Run Physeme jobs on this Ray cluster."
    )
    parser.add_argument(
        "--job-id", type=int, help="Run this job; default: serve all jobs."
    )
    parser.add_argument("--workers", type=int, default=2, help="Actors (one CPU each).")
    parser.add_argument(
        "--address", default="auto", help="Ray cluster (default: this one)."
    )
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )

    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())

    engine = make_engine()  # PHYSEME_STORE_URL
    upgrade_to_head(engine)
    with RayExecutor(args.workers, address=args.address) as executor:
        runner = JobRunner(make_session_factory(engine), executor)
        if args.job_id is None:
            runner.serve(
                stop, on_job=lambda job, state: log.info("job %s: %s", job, state)
            )
            return 0
        runner.recover()
        state = runner.run_job(args.job_id, stop=stop)
        log.info("job %s: %s", args.job_id, state)
        return 0 if state is JobState.COMPLETED else 1


if __name__ == "__main__":
    sys.exit(main())
