"""``physeme jobs ...``: submit, list, show (and watch) and cancel jobs over REST.

These commands talk to a running ``physeme serve`` (``--server`` / ``PHYSEME_SERVER``)
with an API token (``--token`` / ``PHYSEME_TOKEN``, from ``physeme token create``).
"""

from __future__ import annotations

import json
import time
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from physeme.api.client import ApiClient, new_idempotency_key
from physeme.api.schemas import JobKind, JobPublic, JobSummaryPublic
from physeme.cli.common import OutputFormat, console, err_console, print_json
from physeme.errors import PhysemeError
from physeme.jobs.states import JobState

app = typer.Typer(help="Submit, list, watch and cancel jobs on a Physeme server (REST).")

#: Where the CLI looks for the server when neither --server nor PHYSEME_SERVER is set.
DEFAULT_SERVER = "http://127.0.0.1:8080"

Server = Annotated[
    str,
    typer.Option(
        "--server", envvar="PHYSEME_SERVER", show_envvar=True, help="Base URL of the server."
    ),
]
Token = Annotated[
    str | None,
    typer.Option(
        "--token",
        envvar="PHYSEME_TOKEN",
        show_envvar=True,
        help="API token (from `physeme token create`).",
        show_default=False,
    ),
]
Output = Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")]


class NoTokenError(PhysemeError):
    """No API token was given."""


class JobNotCompletedError(PhysemeError):
    """A watched job ended in a state other than completed."""


@app.callback()
def jobs() -> None:
    """Submit, list, watch and cancel jobs on a Physeme server (REST)."""


def _client(server: str, token: str | None) -> ApiClient:
    if not token:
        raise NoTokenError("no API token: pass --token or set PHYSEME_TOKEN")
    return ApiClient(server, token)


def _parse_option(text: str) -> tuple[str, object]:
    name, sep, raw = text.partition("=")
    if not sep or not name:
        raise typer.BadParameter(f"{text!r}: expected NAME=VALUE", param_hint="--option")
    try:
        value: object = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare word, e.g. output_dir=results/run1
    return name.strip(), value


def _eta(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    whole = round(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def _print_job(job: JobPublic) -> None:
    console.print(f"[bold]job {job.id}[/] ({job.kind}): {job.state}", highlight=False)
    done = job.frames_done + job.frames_failed
    lines = [
        ("model", str(job.model_id)),
        ("capture", str(job.capture_id) if job.capture_id is not None else "-"),
        ("takes", ", ".join(t.name for t in job.takes) or "-"),
        (
            "frames",
            f"{done} of {job.frames_total} committed ({job.frames_failed} failed)"
            if job.frames_total
            else f"{done} committed (not planned yet)",
        ),
        ("rate", f"{job.frames_per_second:.2f} frames/s" if job.frames_per_second else "-"),
        ("eta", _eta(job.eta_seconds)),
    ]
    if job.residual is not None:
        r = job.residual
        lines.append(
            (
                "residual",
                (
                    f"RMS mean {r.mean:.3f} mm, p50 {r.p50:.3f}, p90 {r.p90:.3f}, "
                    f"max {r.max:.3f} ({r.count} frames)"
                ),
            )
        )
    if job.error:
        lines.append(("note", job.error))
    lines.append(("created", job.created_at.isoformat()))
    if job.finished_at:
        lines.append(("finished", job.finished_at.isoformat()))
    for label, value in lines:
        console.print(f"  {label:<9} {value}", highlight=False)


@app.command("submit")
def submit_command(
    capture: Annotated[int, typer.Option(min=1, help="The capture's id (see the server).")],
    model: Annotated[
        str, typer.Option(help="The face model: its id, or its content hash (64 hex digits).")
    ],
    take: Annotated[
        list[str] | None,
        typer.Option(help="A take to solve, by name (repeatable); default: all takes."),
    ] = None,
    kind: Annotated[JobKind, typer.Option(help="What the job does.")] = JobKind.INVERSE,
    option: Annotated[
        list[str] | None,
        typer.Option(
            help="A job option NAME=VALUE (repeatable; VALUE is JSON or a bare word), "
            "e.g. temporal_weight=0.2 or output_dir=runs/take1."
        ),
    ] = None,
    idempotency_key: Annotated[
        str | None,
        typer.Option(
            help="Reuse to make a retried submission return the same job (default: random)."
        ),
    ] = None,
    server: Server = DEFAULT_SERVER,
    token: Token = None,
    output: Output = OutputFormat.table,
) -> None:
    """Submit a job; prints its id. Repeating with the same --idempotency-key is safe."""
    body: dict[str, object] = {"kind": kind.value, "capture_id": capture}
    if model.isdigit():
        body["model_id"] = int(model)
    else:
        body["model_hash"] = model
    body["takes"] = list(take) if take else "all"
    body["options"] = dict(_parse_option(o) for o in option or ())
    key = idempotency_key or new_idempotency_key()
    with _client(server, token) as client:
        job, created = client.submit_job(body, idempotency_key=key)
    if output is OutputFormat.json:
        print_json({"created": created, "idempotency_key": key, "job": job.model_dump(mode="json")})
        return
    verb = "submitted" if created else "already submitted under this key:"
    console.print(f"{verb} job {job.id} ({job.state}); key {key}", highlight=False)


@app.command("list")
def list_command(
    state: Annotated[
        list[JobState] | None, typer.Option(help="Only jobs in this state (repeatable).")
    ] = None,
    kind: Annotated[JobKind | None, typer.Option(help="Only jobs of this kind.")] = None,
    limit: Annotated[int, typer.Option(min=1, max=200, help="Jobs per page.")] = 50,
    cursor: Annotated[
        int | None, typer.Option(min=1, help="Start after this job id (a page's next cursor).")
    ] = None,
    server: Server = DEFAULT_SERVER,
    token: Token = None,
    output: Output = OutputFormat.table,
) -> None:
    """List jobs, newest first, one page (the next page's cursor is printed at the end)."""
    with _client(server, token) as client:
        page = client.list_jobs(
            states=[s.value for s in state or ()],
            kind=kind.value if kind else None,
            limit=limit,
            cursor=cursor,
        )
    if output is OutputFormat.json:
        print_json(page.model_dump(mode="json"))
        return
    table = Table("id", "kind", "state", "frames", "failed", "created")
    for job in page.items:
        table.add_row(
            str(job.id),
            job.kind,
            str(job.state),
            _frames(job),
            str(job.frames_failed),
            job.created_at.strftime("%Y-%m-%d %H:%M:%S"),
        )
    console.print(table)
    if page.next_cursor is not None:
        console.print(f"more: --cursor {page.next_cursor}", highlight=False)


def _frames(job: JobSummaryPublic) -> str:
    done = job.frames_done + job.frames_failed
    return f"{done}/{job.frames_total}" if job.frames_total else str(done)


def _watch(client: ApiClient, job: JobPublic, interval: float) -> JobPublic:
    """Polls until the job is terminal, drawing a progress bar on stderr."""
    columns = (
        TextColumn("job {task.fields[job]} {task.fields[state]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("frames, {task.fields[failed]} failed, ETA {task.fields[eta]}"),
    )
    with Progress(*columns, console=err_console, transient=False) as progress:
        task = progress.add_task(
            "watch", total=job.frames_total or None, job=job.id, state="", failed=0, eta="-"
        )
        while True:
            progress.update(
                task,
                total=job.frames_total or None,
                completed=job.frames_done + job.frames_failed,
                state=str(job.state),
                failed=job.frames_failed,
                eta=_eta(job.eta_seconds),
            )
            if JobState(job.state).is_terminal():
                return job
            time.sleep(interval)
            job = client.get_job(job.id)


@app.command("show")
def show_command(
    job_id: Annotated[int, typer.Argument(min=1, max=2**31 - 1, help="The job's id.")],
    watch: Annotated[
        bool,
        typer.Option(
            help="Poll with a progress bar until the job ends; exit non-zero unless it completed."
        ),
    ] = False,
    interval: Annotated[
        float, typer.Option(min=0.05, help="Seconds between polls with --watch.")
    ] = 2.0,
    server: Server = DEFAULT_SERVER,
    token: Token = None,
    output: Output = OutputFormat.table,
) -> None:
    """Show a job: state, frames done/failed/total, rate, ETA, residuals."""
    with _client(server, token) as client:
        job = client.get_job(job_id)
        if watch:
            job = _watch(client, job, interval)
    if output is OutputFormat.json:
        print_json(job.model_dump(mode="json"))
    else:
        _print_job(job)
    if watch and JobState(job.state) is not JobState.COMPLETED:
        raise JobNotCompletedError(
            f"job {job.id} ended {job.state}" + (f": {job.error}" if job.error else "")
        )


@app.command("cancel")
def cancel_command(
    job_id: Annotated[int, typer.Argument(min=1, max=2**31 - 1, help="The job's id.")],
    server: Server = DEFAULT_SERVER,
    token: Token = None,
    output: Output = OutputFormat.table,
) -> None:
    """Cancel a pending, running or crashed job (a finished job is an error)."""
    with _client(server, token) as client:
        job = client.cancel_job(job_id)
    if output is OutputFormat.json:
        print_json(job.model_dump(mode="json"))
        return
    console.print(f"job {job.id} {job.state}", highlight=False)
