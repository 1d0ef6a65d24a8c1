"""``physeme capture import`` and ``physeme model register``: files into the store."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from physeme.store.models import Capture, Take
from sqlalchemy import create_engine, func, select

PHYSEME = Path(sys.executable).parent / "physeme"


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PHYSEME_STORE_URL": f"sqlite:///{tmp_path / 'store.db'}",
        "PHYSEME_STORE_DATA_DIR": str(tmp_path / "data"),
    }
    return subprocess.run(
        [str(PHYSEME), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )


def test_import_stores_takes_once_and_rejects_bad_files(
    shared_data: Path, tmp_path: Path
) -> None:
    files = [
        str(shared_data / "mocap" / "Vicon.c3d"),
        str(shared_data / "mocap" / "BTS.c3d"),
    ]
    first = _run(
        tmp_path, "capture", "import", *files, "--name", "vendor", "--output", "json"
    )
    assert first.returncode == 0, first.stderr
    result = json.loads(first.stdout)
    assert result["created"] and [t["frames"] for t in result["takes"]] == [580, 675]
    for take in result["takes"]:
        assert (tmp_path / "data" / "takes" / f"{take['sha256']}.npz").is_file()
    again = json.loads(
        _run(
            tmp_path,
            "capture",
            "import",
            *files,
            "--name",
            "vendor",
            "--output",
            "json",
        ).stdout
    )
    assert not again["created"] and again["capture_id"] == result["capture_id"]
    # A bad file among good ones: one-line error, nothing stored.
    bad = _run(
        tmp_path,
        "capture",
        "import",
        str(shared_data / "mocap" / "Qualisys.c3d"),
        str(shared_data / "mocap" / "C3DRotationExample.c3d"),
    )
    assert bad.returncode == 1 and "C3DRotationExample.c3d" in bad.stderr
    assert "Traceback" not in bad.stderr
    engine = create_engine(f"sqlite:///{tmp_path / 'store.db'}")
    with engine.connect() as connection:
        assert (
            connection.execute(select(func.count()).select_from(Capture)).scalar() == 1
        )
        assert connection.execute(select(func.count()).select_from(Take)).scalar() == 2


def test_model_register_is_idempotent(
    generated_face_bundle: Path, tmp_path: Path
) -> None:
    first = _run(tmp_path, "model", "register", str(generated_face_bundle))
    assert first.returncode == 0 and "registered model 1" in first.stdout
    second = _run(tmp_path, "model", "register", str(generated_face_bundle))
    assert "already registered as model 1" in second.stdout
