"""Pieces every CLI command shares: output format, printing JSON, error handling."""

from __future__ import annotations

import enum
import json
import sys
from typing import Any

from rich.console import Console

console = Console()
err_console = Console(stderr=True)


class OutputFormat(str, enum.Enum):
    """How a command prints its result."""

    table = "table"
    json = "json"


def print_json(data: Any) -> None:
    """Writes one JSON document on stdout (nothing else goes to stdout with --output json)."""
    sys.stdout.write(json.dumps(data, indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()
