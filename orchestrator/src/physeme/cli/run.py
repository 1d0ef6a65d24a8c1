"""``physeme run JOB_ID`` and ``physeme runner serve``: the job loop from the command line.

``run`` drives one job (pending, crashed or left running) to its end on a local worker
pool or a Ray cluster; ``runner serve`` keeps picking up jobs submitted through the REST
API (``POST /v1/jobs``) and runs them one after another. Both first recover the store:
jobs left running by a runner that died are marked crashed and resume from their last
committed frames. One runner per store.
"""

from __future__ import annotations

import enum
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any

import typer

from physeme.cli.common import OutputFormat, StoreUrl, console, err_console, open_store, print_json

app = typer.Typer()
"""Holds the one command ``run``; the root app merges it with ``app.add_typer(run.app)``."""

runner_app = typer.Typer(
    help="The job runner as a service: picks up submitted jobs and runs them.",
    no_args_is_help=True,
)


class ExecutorKind(str, enum.Enum):
    """Where shards run."""

    local = "local"
    ray = "ray"


ExecutorOption = Annotated[
    ExecutorKind, typer.Option("--executor", help="local: worker processes here; ray: actors.")
]
WorkersOption = Annotated[
    int, typer.Option("--workers", "-n", min=1, help="Worker processes (local) or actors (ray).")
]
RayAddressOption = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        help="An existing Ray cluster (host:port or auto); default: start Ray in this process.",
    ),
]


@contextmanager
def _runner(
    store_url: str | None, executor: ExecutorKind, workers: int, ray_address: str | None
) -> Iterator[Any]:
    from physeme.jobs.executors import make_executor
    from physeme.jobs.runner import JobRunner
    from physeme.store import make_session_factory

    engine = open_store(store_url)
    with make_executor(executor.value, workers, ray_address=ray_address) as pool:
        yield JobRunner(make_session_factory(engine), pool)
    engine.dispose()


def _stop_on_signals() -> threading.Event:
    """An event set by SIGINT/SIGTERM, so a stop releases shards instead of stranding them."""
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        err_console.print(f"{signal.Signals(signum).name}: stopping after the current frames")
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


@app.command("run")
def run_command(
    job_id: Annotated[int, typer.Argument(min=1, help="The job to run.")],
    executor: ExecutorOption = ExecutorKind.local,
    workers: WorkersOption = 1,
    ray_address: RayAddressOption = None,
    store_url: StoreUrl = None,
    output: Annotated[
        OutputFormat, typer.Option("--output", "-o", help="table or json.")
    ] = OutputFormat.table,
) -> None:
    """Run one job to its end: plan its shards, solve every frame, settle its state.

    Exit status 0 when the job completed, 1 when it failed or was cancelled, 130 when
    stopped by a signal (the job is then crashed and resumes on the next run).
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from physeme.jobs.states import JobState
    from physeme.store import JobProgress, job_progress

    stop = _stop_on_signals()
    with _runner(store_url, executor, workers, ray_address) as runner:
        runner.recover()
        columns = (
            TextColumn(f"job {job_id}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
        )
        with Progress(
            *columns, console=err_console, disable=output is OutputFormat.json
        ) as progress:
            bar = progress.add_task("frames", total=None, rate="")

            def show(p: JobProgress) -> None:
                rate = f"{p.frames_per_second:.2f} frames/s" if p.frames_per_second else ""
                progress.update(
                    bar, total=p.frames_total, completed=p.frames_done + p.frames_failed, rate=rate
                )

            state = runner.run_job(job_id, stop=stop, on_progress=show)
        with runner.sessions() as session:
            final = job_progress(session, job_id)
    summary = {
        "job_id": job_id,
        "state": str(state),
        "frames_total": final.frames_total,
        "frames_done": final.frames_done,
        "frames_failed": final.frames_failed,
        "residual_mean_mm": final.residual.mean if final.residual else None,
    }
    if output is OutputFormat.json:
        print_json(summary)
    else:
        console.print(
            f"job {job_id}: [bold]{state}[/] — {final.frames_done}/{final.frames_total} frames"
            + (f", {final.frames_failed} failed" if final.frames_failed else "")
        )
    if stop.is_set():
        raise typer.Exit(130)
    if state is not JobState.COMPLETED:
        raise typer.Exit(1)


@runner_app.command("serve")
def serve_command(
    executor: ExecutorOption = ExecutorKind.local,
    workers: WorkersOption = 1,
    ray_address: RayAddressOption = None,
    store_url: StoreUrl = None,
) -> None:
    """Run submitted jobs (pending or crashed) one after another until stopped (Ctrl-C)."""
    stop = _stop_on_signals()
    with _runner(store_url, executor, workers, ray_address) as runner:
        err_console.print(f"runner {runner.runner_id}: waiting for jobs")
        runner.serve(stop, on_job=lambda job_id, state: err_console.print(f"job {job_id}: {state}"))
