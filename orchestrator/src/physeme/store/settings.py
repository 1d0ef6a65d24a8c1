"""Configuration of the durable store (environment prefix ``PHYSEME_STORE_``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


def _default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "physeme"


class StoreSettings(BaseSettings):
    """Where the orchestrator's database is and how to talk to it."""

    model_config = SettingsConfigDict(env_prefix="PHYSEME_STORE_", env_file=".env", extra="ignore")

    url: SecretStr | None = Field(
        default=None,
        description="SQLAlchemy URL of the database, e.g. "
        "postgresql+psycopg://user:password@host/physeme. Default: the SQLite file "
        "physeme.db in data_dir. A secret because it may carry a password.",
    )
    data_dir: Path = Field(
        default_factory=_default_data_dir,
        description="Folder of the default SQLite database ($XDG_DATA_HOME/physeme, "
        "else ~/.local/share/physeme); created on first use.",
    )
    sqlite_busy_timeout_s: float = Field(
        default=30.0,
        gt=0,
        description="SQLite only: seconds a connection waits for another's write lock "
        "before failing with 'database is locked'.",
    )
    sqlite_begin: Literal["immediate", "deferred"] = Field(
        default="immediate",
        description="SQLite only: how transactions begin. 'immediate' takes the write lock "
        "at BEGIN, so concurrent writers queue on the busy timeout instead of failing when a "
        "read transaction upgrades to a write; 'deferred' lets read-only sessions run beside "
        "a writer.",
    )
    pool_size: int = Field(
        default=5, ge=1, description="PostgreSQL only: connections kept open in the pool."
    )
    echo: bool = Field(default=False, description="Log every SQL statement (debugging).")

    def resolved_url(self) -> str:
        """The database URL: ``url`` if set, else the SQLite file under ``data_dir``."""
        if self.url is not None:
            return self.url.get_secret_value()
        return f"sqlite:///{self.data_dir / 'physeme.db'}"
