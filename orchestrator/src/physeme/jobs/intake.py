"""Getting a job's inputs into the store: a built model bundle, a capture's marker files.

The CLI (``physeme model register``, ``physeme capture import``) and the demo use these,
so a model or capture enters the store one way: verified first (the bundle's manifest
hash, every marker file read and checked), then recorded; registering the same content
again returns the existing row.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

from sqlalchemy.orm import Session

from physeme.align.files import LABEL_SUFFIXES, read_timeline
from physeme.align.phones import PhoneTimeline
from physeme.capture.arrays import write_take_arrays
from physeme.capture.readers import read_markers
from physeme.model.bundle import read_bundle
from physeme.store.catalog import TakeSpec, register_capture, register_model
from physeme.store.models import Capture, Model


def register_bundle(session: Session, bundle: Path, name: str | None = None) -> tuple[Model, bool]:
    """Records a model bundle (verified by :func:`read_bundle`); ``(row, created)``."""
    model = read_bundle(bundle)
    return register_model(
        session,
        name=name or bundle.resolve().name,
        content_hash=model.sha256,
        path=str(bundle.resolve()),
        node_count=len(model.nodes_m),
        element_count=len(model.tets),
        muscle_count=len(model.muscle_names),
        marker_count=len(model.marker_names),
    )


@dataclasses.dataclass(frozen=True)
class ImportedCapture:
    """What :func:`import_capture_files` stored."""

    capture: Capture
    created: bool
    takes: tuple[TakeSpec, ...]


def take_labels(marker_file: Path, labels: Path | None = None) -> PhoneTimeline | None:
    """A take's phone labels: ``<stem>.TextGrid|.json|.lab`` in ``labels`` if given, else
    beside the marker file; None when there is none.

    Raises:
        LabelError: A label file exists but cannot be read.
    """
    for folder in ([labels] if labels is not None else []) + [marker_file.parent]:
        for suffix in LABEL_SUFFIXES:
            candidate = folder / f"{marker_file.stem}{suffix}"
            if candidate.is_file():
                return read_timeline(candidate)
    return None


def import_capture_files(
    session: Session,
    files: Sequence[Path],
    array_dir: Path,
    name: str | None = None,
    labels: Path | None = None,
) -> ImportedCapture:
    """Reads every marker file (C3D, TRC, CSV) and its phone labels (see
    :func:`take_labels`) — all before anything is stored, so a bad file stores nothing —
    writes each take's arrays content-addressed under ``array_dir`` and records the
    capture (named ``name`` or the first file's folder) with the labels of each take.
    The labels are part of the capture's identity: corrected labels import as a new
    capture.

    Raises:
        CaptureError: A marker file cannot be read or fails its checks.
        LabelError: A label file cannot be read.
    """
    if not files:
        raise ValueError("no marker files given")
    takes = [(path, read_markers(path), take_labels(path, labels)) for path in files]
    specs = []
    for path, take, timeline in takes:
        stored = write_take_arrays(take, array_dir)
        specs.append(
            TakeSpec(
                name=path.stem,
                content_hash=stored.sha256,
                path=str(stored.path),
                frame_count=take.n_frames,
                rate_hz=take.rate_hz,
                marker_count=take.n_markers,
                phones=None if timeline is None else timeline.model_dump(mode="json"),
            )
        )
    identity = hashlib.sha256()
    for spec in specs:
        identity.update(spec.content_hash.encode())
        if spec.phones is not None:
            identity.update(json.dumps(spec.phones, sort_keys=True).encode())
    content_hash = identity.hexdigest()
    capture, created = register_capture(
        session,
        name=name or files[0].resolve().parent.name,
        content_hash=content_hash,
        path=str(array_dir),
        takes=specs,
    )
    return ImportedCapture(capture, created, tuple(specs))
