"""Intake: marker files and their phone labels into the store (real C3D, real database)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.align import PhoneTimeline, write_textgrid
from physeme.align.errors import LabelError
from physeme.capture.c3d import write_c3d
from physeme.capture.take import MarkerTake
from physeme.jobs.intake import import_capture_files
from physeme.physemes.synthetic import synthetic_take
from physeme.store.models import Capture
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker


def _take(folder: Path, name: str, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    take = MarkerTake(
        positions=rng.normal(0, 50, (24, 5, 3)),
        marker_names=tuple(f"m{i}" for i in range(5)),
        rate_hz=120.0,
    )
    return write_c3d(take, folder / f"{name}.c3d")


def _timeline(first_s: float) -> PhoneTimeline:
    return synthetic_take(
        "t", [("pau", first_s), ("m", 0.05), ("aa", 0.05), ("pau", 0.05)]
    )[1]


def test_labels_beside_the_files_are_stored_with_the_takes(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    a, b = _take(tmp_path, "ma", 0), _take(tmp_path, "mo", 1)
    write_textgrid(a.with_suffix(".TextGrid"), _timeline(0.04))  # mo has none
    with sessions.begin() as session:
        imported = import_capture_files(session, [a, b], tmp_path / "arrays", name="s1")
        phones = {t.name: t.phones for t in imported.capture.takes}
    assert PhoneTimeline.model_validate(phones["ma"]) == _timeline(0.04)
    assert phones["mo"] is None
    # Corrected labels (from a folder) are another capture; the same ones are the same.
    fixed = tmp_path / "fixed"
    fixed.mkdir()
    write_textgrid(fixed / "ma.TextGrid", _timeline(0.05))
    with sessions.begin() as session:
        again = import_capture_files(session, [a, b], tmp_path / "arrays", name="s1")
        corrected = import_capture_files(
            session, [a, b], tmp_path / "arrays", name="s1-fixed", labels=fixed
        )
    assert not again.created and again.capture.id == imported.capture.id
    assert corrected.created and corrected.capture.id != imported.capture.id


def test_a_bad_label_file_stores_nothing(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    a = _take(tmp_path, "ma", 0)
    a.with_suffix(".TextGrid").write_text('File type = "ooTextFile"\nnot a textgrid\n')
    with pytest.raises(LabelError), sessions.begin() as session:
        import_capture_files(session, [a], tmp_path / "arrays")
    with sessions() as session:
        assert session.scalar(select(func.count()).select_from(Capture)) == 0
