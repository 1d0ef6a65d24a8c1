"""Configuration from the environment (and ``.env`` files), one class per subsystem.

Each settings class has its own environment prefix, e.g. ``PHYSEME_WORKER_BINARY``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from physeme.errors import PhysemeError

#: The repository checkout this package runs from (for an editable install).
REPO_ROOT = Path(__file__).resolve().parents[3]


class WorkerSettings(BaseSettings):
    """How the orchestrator starts and talks to ``physeme-worker`` processes."""

    model_config = SettingsConfigDict(env_prefix="PHYSEME_WORKER_", env_file=".env", extra="ignore")

    binary: Path | None = Field(
        default=None,
        description="Path of the physeme-worker executable. Default: the build tree "
        "(build/workers/physeme-worker) of this checkout, then $PATH.",
    )
    start_timeout_s: float = Field(
        default=30.0, gt=0, description="Seconds to wait for a new worker's Hello reply."
    )
    request_timeout_s: float = Field(
        default=60.0, gt=0, description="Default seconds to wait for a reply to one request."
    )
    max_message_bytes: int = Field(
        default=256 << 20, gt=0, description="Largest protocol message accepted, in bytes."
    )
    threads: int = Field(
        default=0, ge=0, description="Threads per worker for parallel kernels (0 = all cores)."
    )

    def resolve_binary(self) -> Path:
        """Finds the worker executable or raises a PhysemeError saying where it looked."""
        return find_executable("physeme-worker", self.binary, env_var="PHYSEME_WORKER_BINARY")


def find_executable(name: str, override: Path | None = None, env_var: str | None = None) -> Path:
    """Finds one of the project's C++ executables (physeme-worker, physeme-model, ...).

    Looks at ``override`` if given, else in ``$PHYSEME_BUILD_DIR`` when set (a
    second build tree, e.g. one configured with other options), then at this
    checkout's build tree (``build/workers/NAME``), then on ``$PATH``.

    Raises:
        PhysemeError: not found, naming every place looked at.
    """
    candidates: list[Path] = []
    if override is not None:
        candidates.append(override)
    else:
        build_dir = os.environ.get("PHYSEME_BUILD_DIR")
        if build_dir:
            candidates.append(Path(build_dir) / name)
        candidates.append(REPO_ROOT / "build" / "workers" / name)
        on_path = shutil.which(name)
        if on_path:
            candidates.append(Path(on_path))
    for candidate in candidates:
        if candidate.is_file() and candidate.stat().st_mode & 0o111:
            return candidate
    looked = ", ".join(str(c) for c in candidates) or "$PATH"
    hint = f" or set {env_var}" if env_var else ""
    raise PhysemeError(f"{name} not found (looked at {looked}); run `make build`{hint}")
