"""Configuration of the web page of ``physeme serve`` (environment prefix ``PHYSEME_WEB_``).

Read once per application, at the first request that needs it (so ``physeme serve``
takes it from its environment and a test from the variables it sets).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


def _default_sequence_root() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "physeme" / "sequences"


class WebSettings(BaseSettings):
    """What the dashboard's routes show and how often the live stream looks."""

    model_config = SettingsConfigDict(env_prefix="PHYSEME_WEB_", env_file=".env", extra="ignore")

    sequence_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=lambda: [_default_sequence_root()],
        description="Folders whose skin sequences (sub-folders with a sequence.json, see "
        "physeme.web.sequence; up to two levels deep) the viewer lists. From the "
        "environment: a JSON list or a string separated by os.pathsep (':') or ','. "
        "Default: $XDG_DATA_HOME/physeme/sequences (else ~/.local/share/physeme/sequences).",
    )
    stream_poll_s: float = Field(
        default=1.0,
        gt=0.0,
        le=60.0,
        description="Seconds between looks at a job by its live event stream.",
    )
    stream_keepalive_s: float = Field(
        default=15.0,
        gt=0.0,
        le=300.0,
        description="Longest silence on a live event stream before a keep-alive comment "
        "(proxies close idle connections).",
    )
    stream_max_s: float = Field(
        default=3600.0,
        gt=0.0,
        description="A live event stream ends after this long (the page reconnects).",
    )
    worker_stale_s: float = Field(
        default=30.0,
        gt=0.0,
        description="A worker whose running shard has not sent a heartbeat for this long "
        "is shown as stale (the runner's heartbeat default is every 10 s).",
    )

    @field_validator("sequence_roots", mode="before")
    @classmethod
    def _parse_roots(cls, value: Any) -> Any:
        from physeme.api.settings import _split_list

        return _split_list(value, os.pathsep + ",")

    @field_validator("sequence_roots")
    @classmethod
    def _resolve_roots(cls, roots: list[Path]) -> list[Path]:
        return [root.expanduser().resolve() for root in roots]
