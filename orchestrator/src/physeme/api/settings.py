"""Configuration of the REST service (environment prefix ``PHYSEME_API_``).

The database is configured separately (:class:`physeme.store.StoreSettings`,
``PHYSEME_STORE_URL``): the service and the operator's CLI share it.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


def _default_data_root() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "physeme"


def _split_list(value: Any, separators: str) -> Any:
    """Accepts a JSON list, or a string of items split at any of ``separators``."""
    if not isinstance(value, str):
        return value
    text = value.strip()
    if text.startswith("["):
        return json.loads(text)
    return [part.strip() for part in re.split(f"[{re.escape(separators)}]", text) if part.strip()]


class ApiSettings(BaseSettings):
    """How the REST service listens and what a request may refer to."""

    model_config = SettingsConfigDict(env_prefix="PHYSEME_API_", env_file=".env", extra="ignore")

    host: str = Field(
        default="127.0.0.1",
        description="Interface to listen on; 0.0.0.0 for every interface (behind a proxy).",
    )
    port: int = Field(default=8080, ge=0, le=65535, description="TCP port to listen on.")
    data_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=lambda: [_default_data_root()],
        description="Folders a file path in a request must resolve into (after symlinks); "
        "a relative path is taken relative to the first. From the environment: a JSON list "
        "or a string separated by os.pathsep (':') or ','. Default: $XDG_DATA_HOME/physeme (else "
        "~/.local/share/physeme). An empty list refuses every path.",
    )
    max_body_bytes: int = Field(
        default=1 << 20,
        ge=1,
        description="Largest request body accepted, in bytes; a larger one gets 413.",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Origins allowed to call the API from a browser (CORS). From the environment: a JSON list or a ','-separated string. Empty (the "
        "default) turns CORS off.",
    )
    progress_cache_s: float = Field(
        default=1.0,
        ge=0.0,
        le=60.0,
        description="Seconds GET /v1/jobs/{id} may reuse a job's frame counts, residuals "
        "and ETA (a state change is always seen at once); 0 computes them on every request.",
    )
    shard_max_attempts: int = Field(
        default=3,
        ge=1,
        le=100,
        description="Attempts a shard gets; used at start-up when the shards of interrupted "
        "jobs are released (a shard that has had them all fails).",
    )

    @field_validator("data_roots", mode="before")
    @classmethod
    def _parse_roots(cls, value: Any) -> Any:
        return _split_list(value, os.pathsep + ",")

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _parse_origins(cls, value: Any) -> Any:
        return _split_list(value, ",")

    @field_validator("data_roots")
    @classmethod
    def _resolve_roots(cls, roots: list[Path]) -> list[Path]:
        return [root.expanduser().resolve() for root in roots]
