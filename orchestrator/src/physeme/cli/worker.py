"""``physeme worker ...``: start a C++ worker and talk to it."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from physeme.cli.common import OutputFormat, console, print_json
from physeme.settings import WorkerSettings
from physeme.worker.process import WorkerProcess, ping

app = typer.Typer(help="Start a physeme-worker process and exchange protocol messages with it.")


@app.command("ping")
def ping_command(
    count: Annotated[int, typer.Option(min=1, max=10000, help="Number of Ping round trips.")] = 3,
    binary: Annotated[
        Path | None,
        typer.Option(
            help="physeme-worker executable (default: this checkout's build, then $PATH)."
        ),
    ] = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Start a worker, exchange Hello and Ping, print what it said and the round-trip times."""
    settings = WorkerSettings() if binary is None else WorkerSettings(binary=binary)
    with WorkerProcess(settings, restart_on_death=False) as worker:
        info = worker.info
        times = ping(worker, count=count)
        exit_status = worker.close()
    result = {
        "worker_version": info.worker_version,
        "schema_version": info.schema_version,
        "pid": info.pid,
        "threads": info.threads,
        "max_message_bytes": info.max_message_bytes,
        "libraries": info.libraries,
        "pings": count,
        "round_trip_ms": {
            "min": min(times) * 1e3,
            "median": statistics.median(times) * 1e3,
            "max": max(times) * 1e3,
        },
        "exit_status": exit_status,
    }
    if output is OutputFormat.json:
        print_json(result)
        return
    console.print(
        f"[bold]physeme-worker {info.worker_version}[/] (pid {info.pid}, schema "
        f"{info.schema_version}, {info.threads} threads)"
    )
    table = Table("library", "version (built / loaded)")
    for name, version in info.libraries.items():
        table.add_row(name, version)
    console.print(table)
    rt = result["round_trip_ms"]
    assert isinstance(rt, dict)
    console.print(
        f"{count} ping(s): round trip min {rt['min']:.3f} ms, median {rt['median']:.3f} ms, "
        f"max {rt['max']:.3f} ms; worker exited with status {exit_status}"
    )
