"""``physeme physemes ...``: rebuild the physeme store (the nightly job), list and show sets.

These commands open the database themselves (``--store-url`` / ``PHYSEME_STORE_URL``,
default: the SQLite file in the physeme data folder), like ``physeme token``.

By default ``rebuild`` reads the completed inverse jobs' frame results from the store
with the phone labels stored with their takes (imported beside the marker files);
``--labels DIR`` overrides labels (hand corrections), ``--source DIR`` reads everything
from files instead (per take ``NAME.npz`` + ``NAME.json``).
The heavy imports (numpy, torch, SQLAlchemy) happen inside the commands, so that
``physeme --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from physeme.cli.common import OutputFormat, StoreUrl, console, err_console, open_store, print_json

if TYPE_CHECKING:
    from physeme.store.models import PhysemeSet

app = typer.Typer(help="Build (nightly), list and inspect the versioned physeme store.")

Output = Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")]


@app.callback()
def physemes() -> None:
    """Build (nightly), list and inspect the versioned physeme store."""


@app.command("rebuild")
def rebuild_command(
    source: Annotated[
        Path | None,
        typer.Option(
            help="Read takes from this folder (NAME.npz + NAME.json|TextGrid|lab per take) "
            "instead of the store.",
            file_okay=False,
            show_default=False,
        ),
    ] = None,
    labels: Annotated[
        Path | None,
        typer.Option(
            help="Phone labels that override those stored with the takes (e.g. corrected "
            "by hand): `LABELS/<capture>/<take>.json|TextGrid|lab` or `LABELS/<take>.<ext>`.",
            file_okay=False,
            show_default=False,
        ),
    ] = None,
    keep: Annotated[int, typer.Option(min=1, help="Usable sets to keep (current included).")] = 3,
    max_lead_s: Annotated[
        float, typer.Option(min=0.0, help="Longest lead-in/out cut, seconds.")
    ] = 0.3,
    residual_reference_mm: Annotated[
        float, typer.Option(min=1e-9, help="Marker RMS (mm) at which quality halves.")
    ] = 1.0,
    max_residual_mm: Annotated[
        float, typer.Option(min=0.0, help="A physeme above this marker RMS (mm) is out of bounds.")
    ] = 3.0,
    max_failed_fraction: Annotated[
        float,
        typer.Option(min=0.0, max=1.0, help="A physeme with more failed frames is out of bounds."),
    ] = 0.25,
    max_out_of_bounds: Annotated[
        float,
        typer.Option(min=0.0, max=1.0, help="Share of out-of-bounds physemes that fails the set."),
    ] = 0.05,
    require_all_phones: Annotated[
        bool, typer.Option(help="Fail the set when a phone of the Festival set is missing.")
    ] = False,
    allow_coverage_loss: Annotated[
        bool, typer.Option(help="Accept a set that covers fewer phones than the current one.")
    ] = False,
    force: Annotated[
        bool, typer.Option(help="Build a new version even if the inputs are unchanged.")
    ] = False,
    store_url: StoreUrl = None,
    output: Output = OutputFormat.table,
) -> None:
    """Rebuild the physeme store: extract, build a new version, validate, switch atomically.

    Idempotent: unchanged inputs (by content hash) make no new version ("up to date").
    Readers keep reading the current set until the new one is switched in. Exit code 1
    when the new set fails validation (the current set then stays current).
    """
    from physeme.physemes import (
        ExtractOptions,
        RebuildError,
        RebuildOptions,
        inputs_from_directory,
        inputs_from_store,
        rebuild,
    )
    from physeme.store import make_session_factory
    from physeme.store.physemes import SetValidation

    if source is not None and labels is not None:
        raise typer.BadParameter("give --source DIR or --labels DIR, not both")
    options = RebuildOptions(
        extract=ExtractOptions(max_lead_s=max_lead_s, residual_reference_mm=residual_reference_mm),
        validation=SetValidation(
            require_all_phones=require_all_phones,
            allow_coverage_loss=allow_coverage_loss,
            max_residual_rms_mm=max_residual_mm,
            max_failed_fraction=max_failed_fraction,
            max_out_of_bounds_fraction=max_out_of_bounds,
        ),
        keep=keep,
        force=force,
    )
    engine = open_store(store_url)
    try:
        sessions = make_session_factory(engine)
        with err_console.status("Reading inputs ...") as status:
            if source is not None:
                inputs = inputs_from_directory(source)
            else:
                with sessions() as session:
                    inputs = inputs_from_store(session, labels)
            if not inputs.takes:
                raise RebuildError(
                    "no takes to cut: " + ("; ".join(inputs.skipped) or "no completed jobs")
                )
            outcome = rebuild(
                sessions, inputs, options, progress=lambda m: status.update(f"{m} ...")
            )
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json(outcome.to_json())
    else:
        _print_outcome(outcome.to_json(), inputs.source)
    if outcome.status == "failed":
        raise typer.Exit(1)


def _print_outcome(outcome: dict[str, Any], source: str) -> None:
    status = outcome["status"]
    version = outcome["version"]
    if status == "up_to_date":
        console.print(f"up to date: version {version} was built from these inputs ({source})")
    elif status == "switched":
        made = "new version" if outcome["new_version"] else "version"
        console.print(
            f"switched: {made} {version} is current ({outcome['physemes']} physemes from "
            f"{source}; {outcome['dropped']} phone(s) outside the signals)"
        )
        if outcome["retired_ids"]:
            console.print(f"retired set(s): {', '.join(map(str, outcome['retired_ids']))}")
    else:
        new = "" if outcome["new_version"] else " (inputs unchanged since then)"
        err_console.print(f"[bold red]validation failed[/]: version {version}{new}")
        for problem in (outcome["report"] or {}).get("problems", []):
            err_console.print(f"  - {problem}")
    report = outcome["report"] or {}
    if report.get("missing"):
        console.print(f"missing phone(s): {', '.join(report['missing'])}")
    for skipped in outcome["skipped"]:
        console.print(f"skipped: {skipped}")


def _set_json(physeme_set: PhysemeSet) -> dict[str, Any]:
    report = physeme_set.report or {}
    return {
        "id": physeme_set.id,
        "version": physeme_set.version,
        "state": str(physeme_set.state),
        "created_at": physeme_set.created_at.isoformat(),
        "switched_at": physeme_set.switched_at.isoformat() if physeme_set.switched_at else None,
        "records": physeme_set.record_count,
        "takes": physeme_set.take_count,
        "phones": physeme_set.phone_count,
        "source": physeme_set.source,
        "source_job_ids": list(physeme_set.source_job_ids),
        "input_hash": physeme_set.input_hash,
        "mean_quality": report.get("mean_quality"),
        "missing_phones": report.get("missing", []),
    }


@app.command("list")
def list_command(store_url: StoreUrl = None, output: Output = OutputFormat.table) -> None:
    """List the physeme sets, newest first (the current one is marked)."""
    from physeme.store import make_session_factory
    from physeme.store.physemes import list_sets

    engine = open_store(store_url)
    try:
        with make_session_factory(engine)() as session:
            sets = [_set_json(s) for s in list_sets(session)]
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json(sets)
        return
    table = Table("version", "state", "created (UTC)", "physemes", "takes", "phones", "missing")
    table.add_column("quality", justify="right")
    for s in sets:
        state = f"[bold green]{s['state']}[/]" if s["state"] == "current" else s["state"]
        table.add_row(
            str(s["version"]),
            state,
            s["created_at"][:16].replace("T", " "),
            str(s["records"]),
            str(s["takes"]),
            str(s["phones"]),
            str(len(s["missing_phones"])),
            "-" if s["mean_quality"] is None else f"{s['mean_quality']:.3f}",
        )
    console.print(table)
    if not sets:
        console.print("no physeme sets yet: run `physeme physemes rebuild`")


@app.command("show")
def show_command(
    version: Annotated[
        int | None,
        typer.Argument(help="The set's version (default: the current set).", show_default=False),
    ] = None,
    store_url: StoreUrl = None,
    output: Output = OutputFormat.table,
) -> None:
    """Show one set: its validation report and per-phone statistics."""
    from physeme.store import NotFoundError, make_session_factory
    from physeme.store.physemes import current_set, get_set_by_version, phone_statistics

    engine = open_store(store_url)
    try:
        with make_session_factory(engine)() as session:
            if version is None:
                chosen = current_set(session)
                if chosen is None:
                    raise NotFoundError("no current physeme set: run `physeme physemes rebuild`")
            else:
                chosen = get_set_by_version(session, version)
            data = _set_json(chosen)
            data["report"] = chosen.report
            data["phones_detail"] = [
                {
                    "label": s.label,
                    "count": s.count,
                    "mean_duration_s": s.mean_duration_s,
                    "mean_quality": s.mean_quality,
                }
                for s in phone_statistics(session, chosen.id)
            ]
    finally:
        engine.dispose()
    if output is OutputFormat.json:
        print_json(data)
        return
    console.print(
        f"version {data['version']} ({data['state']}): {data['records']} physemes, "
        f"{data['takes']} takes, {data['phones']} phones; source {data['source']}"
    )
    report = data["report"] or {}
    for problem in report.get("problems", []):
        console.print(f"  problem: {problem}")
    if report.get("missing"):
        console.print(f"  missing phone(s): {', '.join(report['missing'])}")
    table = Table("phone", "count", "mean duration (ms)", "mean quality")
    for row in data["phones_detail"]:
        table.add_row(
            row["label"],
            str(row["count"]),
            f"{row['mean_duration_s'] * 1e3:.0f}",
            f"{row['mean_quality']:.3f}",
        )
    console.print(table)
    if not data["phones_detail"]:
        console.print("(no records: the set is retired or empty)")
