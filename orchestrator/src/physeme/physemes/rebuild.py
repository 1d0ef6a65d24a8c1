"""The nightly rebuild: inputs → physemes → a new set → validated → switched in.

:func:`rebuild` owns its transactions (it is a job, like the inverse job loop):

1. one read: if the current set was built from the same inputs (same content hash of
   the inputs and options) there is nothing to do ("up to date"); if a validated set
   was (a rebuild that died before switching), it is switched in; if a failed set was,
   the same failure is reported again without a new version (unless ``force``);
2. extraction, outside any transaction (CPU only);
3. one transaction: :func:`~physeme.store.physemes.build_set` +
   :func:`~physeme.store.physemes.validate_set` — a crash leaves nothing behind;
4. one transaction: :func:`~physeme.store.physemes.switch_current` (only if validated).

Readers reading meanwhile see the old current set until step 4 commits, then the new
one (see :mod:`physeme.store.physemes`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from physeme.physemes.extract import ExtractOptions, extract_physemes
from physeme.physemes.physeme import Physeme
from physeme.physemes.sources import Inputs
from physeme.store.models import PhysemeSetState
from physeme.store.physemes import (
    SetValidation,
    build_set,
    current_set,
    find_set_by_hash,
    lock_physeme_sets,
    switch_current,
    validate_set,
)

#: Changes whenever extraction changes what it makes of the same inputs.
EXTRACTION_FORMAT = 1

RebuildStatus = Literal["up_to_date", "switched", "failed"]


@dataclasses.dataclass(frozen=True)
class RebuildOptions:
    """How a rebuild cuts, checks and keeps sets.

    Attributes:
        extract: Lead lengths and the quality scale.
        validation: What a set must satisfy to be switched in.
        keep: Usable sets to keep, the current one included.
        force: Build a new version even when the inputs are unchanged.
    """

    extract: ExtractOptions = dataclasses.field(default_factory=ExtractOptions)
    validation: SetValidation = dataclasses.field(default_factory=SetValidation)
    keep: int = 3
    force: bool = False

    def to_json(self) -> dict[str, Any]:
        """Extraction and validation options as JSON (what the set's content depends on)."""
        return {
            "extract": dataclasses.asdict(self.extract),
            "validation": self.validation.to_json(),
            "extraction_format": EXTRACTION_FORMAT,
        }


@dataclasses.dataclass(frozen=True)
class RebuildOutcome:
    """What a rebuild did.

    Attributes:
        status: ``up_to_date`` (no new version), ``switched`` (a set became current) or
            ``failed`` (the set failed validation; the current set is untouched).
        set_id: The set concerned (the current one when up to date).
        version: Its version.
        input_hash: Content hash of the inputs and options.
        new_version: Whether this rebuild wrote a new set.
        physemes: Physemes cut (0 when nothing was built).
        dropped: Phone intervals the signals did not cover.
        skipped: Takes that could not be used, with why.
        retired_ids: Sets retired by the switch.
        report: The set's validation report.
    """

    status: RebuildStatus
    set_id: int
    version: int
    input_hash: str
    new_version: bool
    physemes: int = 0
    dropped: int = 0
    skipped: tuple[str, ...] = ()
    retired_ids: tuple[int, ...] = ()
    report: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The outcome as JSON (``--output json``)."""
        data = dataclasses.asdict(self)
        data["skipped"] = list(self.skipped)
        data["retired_ids"] = list(self.retired_ids)
        return data


def input_hash(inputs: Inputs, options: RebuildOptions) -> str:
    """SHA-256 (hex) over every take's arrays and phones, and the options that matter."""
    digest = hashlib.sha256()

    def add(label: str, data: bytes) -> None:
        digest.update(label.encode())
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)

    add("options", json.dumps(options.to_json(), sort_keys=True).encode())
    for take in sorted(inputs.takes, key=lambda t: t.signals.take):
        s = take.signals
        add("take", s.take.encode())
        add("rate", np.float64(s.rate_hz).tobytes())
        add("activations", np.ascontiguousarray(s.activations, dtype="<f4").tobytes())
        add("shape", np.asarray(s.activations.shape, dtype="<i8").tobytes())
        add("jaw", np.ascontiguousarray(s.jaw, dtype="<f4").tobytes())
        poses = (
            b"-" if s.head_poses is None else np.ascontiguousarray(s.head_poses, "<f8").tobytes()
        )
        add("poses", poses)
        rms = (
            b"-"
            if s.marker_rms_mm is None
            else np.ascontiguousarray(s.marker_rms_mm, "<f8").tobytes()
        )
        add("rms", rms)
        add("failed", s.failed_mask().tobytes())
        add("take_id", str(s.take_id).encode())
        add("timeline", take.timeline.model_dump_json().encode())
    return digest.hexdigest()


def extract_all(inputs: Inputs, options: ExtractOptions) -> tuple[list[Physeme], int]:
    """Every take's physemes in take order, and how many intervals were dropped."""
    physemes: list[Physeme] = []
    dropped = 0
    for take in inputs.takes:
        result = extract_physemes(take.signals, take.timeline, options)
        physemes.extend(result.physemes)
        dropped += len(result.dropped)
    return physemes, dropped


def rebuild(
    sessions: sessionmaker[Session],
    inputs: Inputs,
    options: RebuildOptions | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> RebuildOutcome:
    """Rebuilds the physeme store from ``inputs`` (see the module docs for the steps).

    Args:
        sessions: Session factory; the rebuild commits its own transactions.
        inputs: The takes (see :mod:`physeme.physemes.sources`).
        options: Extraction, validation and retention.
        progress: Called with a short message before each step.

    Returns:
        What happened; a failed validation is an outcome, not an exception.
    """
    options = options if options is not None else RebuildOptions()
    say = progress if progress is not None else (lambda _message: None)
    digest = input_hash(inputs, options)
    with sessions.begin() as session:
        current = current_set(session)
        existing = None if options.force else find_set_by_hash(session, digest)
        if existing is not None:
            if current is not None and existing.id == current.id:
                return RebuildOutcome(
                    status="up_to_date",
                    set_id=current.id,
                    version=current.version,
                    input_hash=digest,
                    new_version=False,
                    skipped=inputs.skipped,
                    report=current.report,
                )
            if existing.state is PhysemeSetState.FAILED:
                return RebuildOutcome(
                    status="failed",
                    set_id=existing.id,
                    version=existing.version,
                    input_hash=digest,
                    new_version=False,
                    skipped=inputs.skipped,
                    report=existing.report,
                )
            existing_id = existing.id
        else:
            existing_id = None
    if existing_id is None:
        say("extracting physemes")
        physemes, dropped = extract_all(inputs, options.extract)
        say(f"writing {len(physemes)} physemes")
        with sessions.begin() as session:
            # A rebuild running beside this one may have built the same set meanwhile.
            lock_physeme_sets(session)
            raced = None if options.force else find_set_by_hash(session, digest)
            if raced is not None:
                return RebuildOutcome(
                    status="failed" if raced.state is PhysemeSetState.FAILED else "up_to_date",
                    set_id=raced.id,
                    version=raced.version,
                    input_hash=digest,
                    new_version=False,
                    skipped=inputs.skipped,
                    report=raced.report,
                )
            built = build_set(
                session,
                physemes,
                input_hash=digest,
                source=inputs.source,
                source_job_ids=inputs.job_ids,
                options=options.to_json(),
            )
            say("validating")
            checked = validate_set(session, built.id, options.validation)
            set_id, version, report = checked.id, checked.version, checked.report
            failed = checked.state is PhysemeSetState.FAILED
        if failed:
            return RebuildOutcome(
                status="failed",
                set_id=set_id,
                version=version,
                input_hash=digest,
                new_version=True,
                physemes=len(physemes),
                dropped=dropped,
                skipped=inputs.skipped,
                report=report,
            )
        new_version = True
    else:
        set_id, physemes, dropped, new_version = existing_id, [], 0, False
    say("switching")
    with sessions.begin() as session:
        switched = switch_current(session, set_id, keep=options.keep)
        return RebuildOutcome(
            status="switched",
            set_id=switched.current.id,
            version=switched.current.version,
            input_hash=digest,
            new_version=new_version,
            physemes=len(physemes),
            dropped=dropped,
            skipped=inputs.skipped,
            retired_ids=switched.retired_ids,
            report=switched.current.report,
        )
