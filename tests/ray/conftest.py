"""A real Ray cluster on loopback for the session: head + 2 worker nodes (``ray.sh``).

Started with ``ray start`` by ``tests/services/ray.sh`` (one CPU and a 200 MB object store
per worker node, none on the head), stopped after the session. Outside CI a machine where
Ray cannot start skips these tests; in CI (``CI=true``) that is a failure.

The tiny model, the synthetic take and the store come from ``tests/jobs/conftest.py``.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from physeme.store import StoreSettings, make_engine, upgrade_to_head
from sqlalchemy import Engine

REPO_ROOT = Path(__file__).resolve().parents[2]
RAY_SH = REPO_ROOT / "tests" / "services" / "ray.sh"


def _load(name: str, path: Path) -> Any:
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


_jobs = _load(
    "physeme_tests_jobs_helpers", REPO_ROOT / "tests" / "jobs" / "conftest.py"
)
# The store's per-test wiping session factory, on the SQLite engine below (the Ray path
# does not depend on the database; the local-executor tests cover PostgreSQL).
sessions = _jobs.sessions
tiny_model = _jobs.tiny_model
tiny_capture = _jobs.tiny_capture


@pytest.fixture(scope="session")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    """A migrated SQLite store for the session."""
    url = f"sqlite:///{tmp_path_factory.mktemp('ray-store') / 'store.db'}"
    store = make_engine(url, StoreSettings(sqlite_busy_timeout_s=10))
    upgrade_to_head(store)
    yield store
    store.dispose()


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


@dataclass(frozen=True)
class RayCluster:
    """A running loopback cluster: its address and the folder ray.sh manages."""

    address: str
    directory: Path

    def kill_node(self, index: int) -> None:
        """Kills worker node ``index`` (1-based) with SIGKILL, as a machine failure would."""
        subprocess.run(
            [str(RAY_SH), "kill-node", str(self.directory), str(index)],
            check=True, capture_output=True, timeout=30,
        )  # fmt: skip


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[RayCluster]:
    # A short path: Ray's unix sockets live under it (108-byte limit).
    directory = Path(tempfile.mkdtemp(prefix="phray-", dir="/tmp"))
    try:
        started = subprocess.run(
            [str(RAY_SH), "start", str(directory), "2"],
            capture_output=True, text=True, timeout=180, check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as error:
        started = subprocess.CompletedProcess([], 1, "", str(error))
    if started.returncode != 0:
        subprocess.run(
            [str(RAY_SH), "stop", str(directory)], capture_output=True, check=False
        )
        shutil.rmtree(directory, ignore_errors=True)
        message = f"could not start a Ray cluster with {RAY_SH}: {started.stderr.strip()[-2000:]}"
        if _in_ci():
            pytest.fail(message)
        pytest.skip(message)
    os.environ["RAY_AUTH_MODE"] = "disabled"
    try:
        yield RayCluster(
            address=started.stdout.strip().splitlines()[-1], directory=directory
        )
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        subprocess.run(
            [str(RAY_SH), "stop", str(directory)],
            capture_output=True,
            check=False,
            timeout=60,
        )
