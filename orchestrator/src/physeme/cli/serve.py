"""``physeme serve``: run the REST service (and migrate the database first)."""

from __future__ import annotations

from typing import Annotated

import typer

from physeme.cli.common import err_console

app = typer.Typer()
"""Holds the one command ``serve``; the root app merges it with ``app.add_typer(serve.app)``."""


@app.command("serve")
def serve_command(
    host: Annotated[
        str | None,
        typer.Option(help="Interface to listen on (default: PHYSEME_API_HOST, else 127.0.0.1)."),
    ] = None,
    port: Annotated[
        int | None,
        typer.Option(min=0, max=65535, help="TCP port (default: PHYSEME_API_PORT, else 8080)."),
    ] = None,
    store_url: Annotated[
        str | None,
        typer.Option(
            envvar="PHYSEME_STORE_URL",
            show_envvar=True,
            help="Database URL: sqlite:///PATH or postgresql+psycopg://... "
            "(default: the SQLite file in the physeme data folder).",
            show_default=False,
        ),
    ] = None,
    log_level: Annotated[
        str, typer.Option(help="uvicorn log level: critical, error, warning, info, debug.")
    ] = "info",
) -> None:
    """Serve the REST API: jobs, progress, frame results, captures, models, /metrics.

    At start-up the database is migrated to this release's schema and jobs left running
    by a previous orchestrator are marked crashed (their shards resume when the job does).
    """
    # Imported here: the server's dependencies are not for every `physeme` command.
    import uvicorn
    from pydantic import SecretStr

    from physeme.api.app import create_app
    from physeme.api.settings import ApiSettings
    from physeme.api.startup import prepare_store
    from physeme.store import StoreSettings, make_engine

    settings = ApiSettings()
    if host is not None:
        settings = settings.model_copy(update={"host": host})
    if port is not None:
        settings = settings.model_copy(update={"port": port})
    store_settings = (
        StoreSettings() if store_url is None else StoreSettings(url=SecretStr(store_url))
    )
    engine = make_engine(settings=store_settings)
    report = prepare_store(engine, shard_max_attempts=settings.shard_max_attempts)
    err_console.print(
        f"database at revision {report.revision}; "
        + (
            f"{len(report.interrupted_job_ids)} interrupted job(s) marked crashed: "
            + ", ".join(map(str, report.interrupted_job_ids))
            if report.interrupted_job_ids
            else "no interrupted jobs"
        ),
        highlight=False,
    )
    api = create_app(settings, engine=engine, store_settings=store_settings)
    uvicorn.run(
        api,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        # An open dashboard tab holds an event stream; do not wait on it forever.
        timeout_graceful_shutdown=5,
    )
    engine.dispose()
