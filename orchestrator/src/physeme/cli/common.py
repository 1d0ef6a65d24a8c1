"""Pieces every CLI command shares: output format, printing JSON, error handling."""

from __future__ import annotations

import enum
import json
import sys
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

if TYPE_CHECKING:
    from rich.progress import Progress
    from sqlalchemy import Engine

console = Console()
err_console = Console(stderr=True)


class OutputFormat(str, enum.Enum):
    """How a command prints its result."""

    table = "table"
    json = "json"


def progress_bar() -> Progress:
    """The bar a long command draws on stderr: the task's description, the bar, how
    many of how many, the time it has taken and the time left."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
    )


def print_json(data: Any) -> None:
    """Writes one JSON document on stdout (nothing else goes to stdout with --output json)."""
    sys.stdout.write(json.dumps(data, indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


#: The ``--store-url`` option every command that opens the database shares.
StoreUrl = Annotated[
    str | None,
    typer.Option(
        envvar="PHYSEME_STORE_URL",
        show_envvar=True,
        help="Database URL: sqlite:///PATH or postgresql+psycopg://... "
        "(default: the SQLite file in the physeme data folder).",
        show_default=False,
    ),
]


def open_store(store_url: str | None) -> Engine:
    """An engine for ``store_url`` (or the configured store), migrated to the head revision."""
    from pydantic import SecretStr

    from physeme.store import StoreSettings, make_engine, upgrade_to_head

    settings = StoreSettings() if store_url is None else StoreSettings(url=SecretStr(store_url))
    engine = make_engine(settings=settings)
    upgrade_to_head(engine)
    return engine
