"""The FastAPI application of the REST service.

``create_app`` builds it around a store engine; ``physeme serve`` runs it under uvicorn
(after migrating the database and marking interrupted jobs, see
:func:`physeme.api.prepare_store`). OpenAPI: ``/openapi.json``, browsable at ``/docs``.

Auth: everything under ``/v1`` needs a bearer token (viewer or above); submitting and
cancelling jobs need submitter or above; ``/healthz``, ``/metrics`` and the docs are
public.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from sqlalchemy import Engine

from physeme import __version__
from physeme.api.deps import AppState
from physeme.api.errors import install_error_handlers
from physeme.api.metrics import Metrics, MetricsMiddleware
from physeme.api.middleware import BodySizeLimitMiddleware
from physeme.api.progress import ProgressCache
from physeme.api.routes import catalog, jobs, ops, physemes
from physeme.api.settings import ApiSettings
from physeme.store import StoreSettings, make_engine, make_session_factory
from physeme.web import UI_PATH, static_files
from physeme.web import router as dashboard_router


def _read_engine(engine: Engine, store_settings: StoreSettings) -> Engine:
    """An engine for read-only requests: on SQLite one with deferred BEGIN (see AppState)."""
    if engine.dialect.name != "sqlite":
        return engine
    deferred = store_settings.model_copy(update={"sqlite_begin": "deferred"})
    return make_engine(engine.url, deferred)


def create_app(
    settings: ApiSettings | None = None,
    *,
    engine: Engine | None = None,
    store_settings: StoreSettings | None = None,
) -> FastAPI:
    """Builds the REST service.

    Args:
        settings: The service's settings (default: from the environment).
        engine: The store's engine, already migrated (default: one from
            ``store_settings``, disposed of when the app shuts down). The schema is not
            touched here; ``/healthz`` reports whether it is at head.
        store_settings: Used to make the engine(s); default: from the environment.

    Returns:
        The application, ready for uvicorn or a test client.
    """
    settings = settings if settings is not None else ApiSettings()
    store_settings = store_settings if store_settings is not None else StoreSettings()
    owns_engine = engine is None
    engine = engine if engine is not None else make_engine(settings=store_settings)
    read_engine = _read_engine(engine, store_settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        if read_engine is not engine:
            read_engine.dispose()
        if owns_engine:
            engine.dispose()

    app = FastAPI(
        title="Physeme",
        version=__version__,
        summary="Submit and watch inverse jobs of a physics-based face; captures and models.",
        description=(
            "Everything under /v1 needs `Authorization: Bearer <token>` (viewer or above; "
            "submitting and cancelling jobs: submitter or above). /healthz and /metrics are "
            'public. Every error answers `{"error": {"code", "message", "details"}}`.'
        ),
        lifespan=lifespan,
    )
    read_sessions = make_session_factory(read_engine)
    app.state.physeme = AppState(
        settings=settings,
        sessions=make_session_factory(engine),
        read_sessions=read_sessions,
        progress=ProgressCache(settings.progress_cache_s),
    )
    app.state.engine = read_engine
    app.state.metrics = Metrics(read_sessions)
    install_error_handlers(app)
    app.include_router(jobs.router)
    app.include_router(catalog.router)
    app.include_router(ops.router)
    app.include_router(physemes.router)
    app.include_router(dashboard_router)
    app.mount(UI_PATH, static_files(), name="ui")
    # Added last = outermost: the size limit runs before anything reads the body, and the
    # metrics see every answer, 413s included.
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
            expose_headers=["Location", "Idempotent-Replayed"],
        )
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    return app
