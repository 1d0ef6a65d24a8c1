"""The REST service: FastAPI app, settings, HTTP client.

    app = create_app(ApiSettings(), engine=engine)     # serve with uvicorn

``physeme serve`` runs it; ``physeme jobs ...`` talks to it through :class:`ApiClient`.
The names below are imported on first use, so a client (the CLI) does not pay for
importing the server (FastAPI, SQLAlchemy).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from physeme.api.app import create_app
    from physeme.api.client import ApiClient, ApiClientError
    from physeme.api.settings import ApiSettings
    from physeme.api.startup import StartupReport, prepare_store

_WHERE = {
    "ApiClient": "physeme.api.client",
    "ApiClientError": "physeme.api.client",
    "ApiSettings": "physeme.api.settings",
    "StartupReport": "physeme.api.startup",
    "create_app": "physeme.api.app",
    "prepare_store": "physeme.api.startup",
}

__all__ = [
    "ApiClient",
    "ApiClientError",
    "ApiSettings",
    "StartupReport",
    "create_app",
    "prepare_store",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'physeme.api' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
