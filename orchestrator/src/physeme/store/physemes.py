"""Physeme sets: versioned, validated, switched in atomically, the last few kept.

A rebuild (see :mod:`physeme.physemes.rebuild`) writes a new set with :func:`build_set`
(state ``building``), checks it with :func:`validate_set` (→ ``validated`` or ``failed``,
with a report), and makes it current with :func:`switch_current`.

**Why readers never see a mix.** Which set is current is one row,
``physeme_current(id = 1, set_id)``. :func:`switch_current` changes it with one
statement (an upsert of that row) inside the caller's transaction, together with the
bookkeeping (``state`` of the old and new set, retirement of sets outside the kept
window, which deletes their records). Readers (:func:`load_current_records`) fetch the
current set's records with **one** SELECT that joins the pointer: one statement reads
one snapshot on PostgreSQL (READ COMMITTED) and on SQLite (WAL), so it sees the pointer
and the records either all before or all after the switching transaction commits —
the old set complete or the new set complete, never a half-deleted or half-written
one. ``state = 'current'`` is also guarded by a partial unique index
(``uq_physeme_sets_one_current``), so no bug can mark two sets current. A partial index
alone would not do: flipping two rows' states in one UPDATE trips a non-deferred
unique check row by row on both backends, depending on row order.

Builders and switchers serialise on a PostgreSQL transaction-level advisory lock (SQLite
serialises writers itself), so versions are allocated without races.

On SQLite, readers should use sessions that begin deferred
(``StoreSettings(sqlite_begin="deferred")``): then they read beside a rebuild instead of
queueing behind its write lock.

Store functions take the caller's session and never commit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from sqlalchemy import Table, delete, func, select, text, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from physeme.align.phones import Phone
from physeme.jobs.states import utc_now
from physeme.store.errors import NotFoundError, StoreError
from physeme.store.models import (
    PHYSEME_DTYPE,
    PhysemeCurrent,
    PhysemeRecord,
    PhysemeSet,
    PhysemeSetState,
)

if TYPE_CHECKING:
    from physeme.physemes.physeme import Physeme

# An arbitrary 64-bit key (not the migration lock's): physeme-set writers go one at a time.
_PG_LOCK_KEY = 0x70687973657473  # "physets"
_POINTER_ID = 1
#: Records per INSERT statement of :func:`build_set`.
INSERT_BATCH = 200
#: Examples of each problem kept in a validation report.
REPORT_EXAMPLES = 20

_ARRAY_FIELDS = ("activations", "jaw", "head_linear_velocity", "head_angular_velocity")


class PhysemeSetStateError(StoreError):
    """A physeme set is not in a state that allows the operation (e.g. switching a failed set)."""


@dataclasses.dataclass(frozen=True)
class SetValidation:
    """What a physeme set must satisfy to be switched in.

    Attributes:
        required_phones: Phones the set should cover (default: the whole Festival set,
            pause included). Every one that is missing is listed in the report.
        require_all_phones: A missing phone fails the set (otherwise it is only reported).
        allow_coverage_loss: A set may cover fewer phones than the current set
            (otherwise losing a phone the current set has fails it).
        max_residual_rms_mm: A physeme whose span's marker RMS is above this, mm, is out
            of bounds.
        max_failed_fraction: A physeme with more failed frames than this share is out
            of bounds.
        max_out_of_bounds_fraction: The set fails when more than this share of its
            physemes is out of bounds.
    """

    required_phones: frozenset[Phone] = frozenset(Phone)
    require_all_phones: bool = False
    allow_coverage_loss: bool = False
    max_residual_rms_mm: float = 3.0
    max_failed_fraction: float = 0.25
    max_out_of_bounds_fraction: float = 0.05

    def __post_init__(self) -> None:
        for name in ("max_residual_rms_mm", "max_failed_fraction", "max_out_of_bounds_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")

    def to_json(self) -> dict[str, Any]:
        """The options as JSON (for the set's ``options`` and the input hash)."""
        data = dataclasses.asdict(self)
        data["required_phones"] = sorted(p.value for p in self.required_phones)
        return data


@dataclasses.dataclass(frozen=True)
class SwitchResult:
    """What :func:`switch_current` did.

    Attributes:
        current: The set that is current now.
        previous_id: The set that was current before (None: none was, or the same set).
        retired_ids: Sets retired (records deleted) by this switch.
        pruned_failed_ids: Failed sets whose records were deleted by this switch.
    """

    current: PhysemeSet
    previous_id: int | None
    retired_ids: tuple[int, ...]
    pruned_failed_ids: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class PhoneStatistics:
    """Per-phone summary of a set: how many physemes, how long, how good."""

    label: str
    count: int
    mean_duration_s: float
    mean_quality: float


def lock_physeme_sets(session: Session) -> None:
    """Waits for other physeme-set writers, until the caller's transaction ends.

    PostgreSQL: a transaction-level advisory lock. SQLite: nothing to do, its writers
    are serialised by the database (``BEGIN IMMEDIATE``).
    """
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_LOCK_KEY})


def _raw(values: np.ndarray[Any, Any]) -> bytes:
    # No finiteness check here: a NaN must reach the store so validation can report it.
    return np.ascontiguousarray(values, dtype=PHYSEME_DTYPE).tobytes()


def _record_values(set_id: int, position: int, physeme: Physeme) -> dict[str, Any]:
    return {
        "set_id": set_id,
        "position": position,
        "label": physeme.label.value,
        "left_label": None if physeme.left is None else physeme.left.value,
        "right_label": None if physeme.right is None else physeme.right.value,
        "take": physeme.take,
        "take_id": physeme.take_id,
        "rate_hz": physeme.rate_hz,
        "start_frame": physeme.start_frame,
        "sample_count": physeme.sample_count,
        "muscle_count": physeme.muscle_count,
        "t0_s": physeme.t0_s,
        "t1_s": physeme.t1_s,
        "lead_in_s": physeme.lead_in_s,
        "lead_out_s": physeme.lead_out_s,
        "activations": _raw(physeme.activations),
        "jaw": _raw(physeme.jaw),
        "head_linear_velocity": _raw(physeme.head_linear_velocity),
        "head_angular_velocity": _raw(physeme.head_angular_velocity),
        "has_head_motion": physeme.has_head_motion,
        "quality": physeme.quality,
        "residual_rms_mm": physeme.residual_rms_mm,
        "residual_max_mm": physeme.residual_max_mm,
        "failed_fraction": physeme.failed_fraction,
    }


def build_set(
    session: Session,
    physemes: Sequence[Physeme],
    *,
    input_hash: str,
    source: str,
    source_job_ids: Sequence[int] = (),
    options: dict[str, Any] | None = None,
) -> PhysemeSet:
    """Writes a new physeme set in state ``building`` with the next version number.

    Args:
        session: The caller's session (flushed, not committed).
        physemes: The set's physemes, in the order they are to be kept.
        input_hash: SHA-256 (hex) of the inputs and options the set was built from.
        source: Where the inputs came from, in words ("store", a folder).
        source_job_ids: The completed jobs whose results were read.
        options: Extraction and validation options, as JSON, kept with the set.

    Returns:
        The new set (``id`` and ``version`` assigned).
    """
    lock_physeme_sets(session)
    latest = session.scalar(select(func.max(PhysemeSet.version)))
    physeme_set = PhysemeSet(
        version=(latest or 0) + 1,
        state=PhysemeSetState.BUILDING,
        input_hash=input_hash,
        source=source,
        source_job_ids=sorted(set(source_job_ids)),
        options=options or {},
        record_count=len(physemes),
        take_count=len({p.take for p in physemes}),
        phone_count=len({p.label for p in physemes}),
    )
    session.add(physeme_set)
    session.flush()
    table = cast(Table, PhysemeRecord.__table__)
    for start in range(0, len(physemes), INSERT_BATCH):
        batch = physemes[start : start + INSERT_BATCH]
        session.execute(
            table.insert(),
            [_record_values(physeme_set.id, start + i, p) for i, p in enumerate(batch)],
        )
    session.flush()
    return physeme_set


def get_set(session: Session, set_id: int) -> PhysemeSet:
    """The set with this id, or NotFoundError."""
    found = session.get(PhysemeSet, set_id, populate_existing=True)
    if found is None:
        raise NotFoundError(f"physeme set {set_id} not found")
    return found


def get_set_by_version(session: Session, version: int) -> PhysemeSet:
    """The set with this version number, or NotFoundError."""
    found = session.scalars(
        select(PhysemeSet)
        .where(PhysemeSet.version == version)
        .execution_options(populate_existing=True)
    ).first()
    if found is None:
        raise NotFoundError(f"physeme set version {version} not found")
    return found


def list_sets(session: Session) -> list[PhysemeSet]:
    """Every set, newest version first."""
    statement = select(PhysemeSet).order_by(PhysemeSet.version.desc())
    return list(session.scalars(statement.execution_options(populate_existing=True)))


def current_set(session: Session) -> PhysemeSet | None:
    """The current set (through the pointer), or None before the first switch."""
    statement = select(PhysemeSet).join(PhysemeCurrent, PhysemeCurrent.set_id == PhysemeSet.id)
    return session.scalars(statement.execution_options(populate_existing=True)).first()


def find_set_by_hash(session: Session, input_hash: str) -> PhysemeSet | None:
    """The newest set built from these inputs that still has its records, or None."""
    statement = (
        select(PhysemeSet)
        .where(
            PhysemeSet.input_hash == input_hash,
            PhysemeSet.state.in_(
                [PhysemeSetState.CURRENT, PhysemeSetState.VALIDATED, PhysemeSetState.FAILED]
            ),
        )
        .order_by(PhysemeSet.version.desc())
    )
    return session.scalars(statement.execution_options(populate_existing=True)).first()


def list_records(session: Session, set_id: int, label: str | None = None) -> list[PhysemeRecord]:
    """A set's records in position order, optionally of one phone label."""
    statement = select(PhysemeRecord).where(PhysemeRecord.set_id == set_id)
    if label is not None:
        statement = statement.where(PhysemeRecord.label == label)
    return list(session.scalars(statement.order_by(PhysemeRecord.position)))


def load_current_records(session: Session) -> tuple[PhysemeSet, list[PhysemeRecord]] | None:
    """The current set and all its records, read by one statement (one snapshot).

    Returns:
        ``(set, records in position order)``, or None before the first switch.
    """
    statement = (
        select(PhysemeSet, PhysemeRecord)
        .join(PhysemeCurrent, PhysemeCurrent.set_id == PhysemeSet.id)
        .join(PhysemeRecord, PhysemeRecord.set_id == PhysemeSet.id)
        .order_by(PhysemeRecord.position)
        .execution_options(populate_existing=True)
    )
    rows = session.execute(statement).all()
    if not rows:
        return None
    return rows[0][0], [row[1] for row in rows]


def phone_statistics(session: Session, set_id: int) -> list[PhoneStatistics]:
    """Count, mean body duration (s) and mean quality of each phone label of a set."""
    statement = (
        select(
            PhysemeRecord.label,
            func.count(),
            func.avg(PhysemeRecord.t1_s - PhysemeRecord.t0_s),
            func.avg(PhysemeRecord.quality),
        )
        .where(PhysemeRecord.set_id == set_id)
        .group_by(PhysemeRecord.label)
        .order_by(PhysemeRecord.label)
    )
    return [
        PhoneStatistics(
            label=str(label), count=int(count), mean_duration_s=float(dur), mean_quality=float(q)
        )
        for label, count, dur, q in session.execute(statement)
    ]


def validate_set(
    session: Session, set_id: int, validation: SetValidation | None = None
) -> PhysemeSet:
    """Checks a ``building`` set and moves it to ``validated`` or ``failed``.

    Checks: at least one physeme; every required phone covered (missing ones are always
    listed; they fail the set only with ``require_all_phones``); no phone of the current
    set lost (unless ``allow_coverage_loss``); every stored array and number finite
    (a NaN fails the set); at most ``max_out_of_bounds_fraction`` of the physemes with a
    residual or failed-frame share beyond the bounds. The report (``set.report``) gives
    the counts, the missing phones and examples of each problem.

    Args:
        session: The caller's session (flushed, not committed).
        set_id: The set, in state ``building``.
        validation: The bounds.

    Returns:
        The set, now ``validated`` or ``failed``, with its report.

    Raises:
        NotFoundError: No such set.
        PhysemeSetStateError: The set is not ``building``.
    """
    validation = validation if validation is not None else SetValidation()
    physeme_set = get_set(session, set_id)
    if physeme_set.state is not PhysemeSetState.BUILDING:
        raise PhysemeSetStateError(
            f"physeme set {set_id} (version {physeme_set.version}) is {physeme_set.state}, "
            "only a building set can be validated"
        )
    problems: list[str] = []
    non_finite: list[dict[str, Any]] = []
    out_of_bounds: list[dict[str, Any]] = []
    non_finite_count = 0
    out_of_bounds_count = 0
    covered: set[str] = set()
    records = list_records(session, set_id)
    for record in records:
        covered.add(record.label)
        where = {"position": record.position, "label": record.label, "take": record.take}
        bad = [name for name in _ARRAY_FIELDS if not np.all(np.isfinite(record.array(name)))]
        scalars = {
            "t0_s": record.t0_s,
            "t1_s": record.t1_s,
            "lead_in_s": record.lead_in_s,
            "lead_out_s": record.lead_out_s,
            "quality": record.quality,
            "failed_fraction": record.failed_fraction,
        }
        bad += [name for name, value in scalars.items() if not math.isfinite(value)]
        if bad:
            non_finite_count += 1
            if len(non_finite) < REPORT_EXAMPLES:
                non_finite.append({**where, "fields": bad})
        reasons = []
        rms = record.residual_rms_mm
        if rms is not None and rms > validation.max_residual_rms_mm:
            reasons.append(f"residual {rms:.3g} mm > {validation.max_residual_rms_mm:g} mm")
        if record.failed_fraction > validation.max_failed_fraction:
            reasons.append(
                f"failed frames {record.failed_fraction:.0%} > {validation.max_failed_fraction:.0%}"
            )
        if reasons:
            out_of_bounds_count += 1
            if len(out_of_bounds) < REPORT_EXAMPLES:
                out_of_bounds.append({**where, "reasons": reasons})

    required = sorted(p.value for p in validation.required_phones)
    missing = [label for label in required if label not in covered]
    if not records:
        problems.append("the set has no physemes")
    if missing and validation.require_all_phones:
        problems.append(f"{len(missing)} required phone(s) missing: {', '.join(missing)}")
    current = current_set(session)
    lost: list[str] = []
    if current is not None and current.id != set_id:
        had = set(
            session.scalars(
                select(PhysemeRecord.label).where(PhysemeRecord.set_id == current.id).distinct()
            )
        )
        lost = sorted(had - covered)
        if lost and not validation.allow_coverage_loss:
            problems.append(
                f"covers fewer phones than the current set (version {current.version}): "
                f"lost {', '.join(lost)}"
            )
    if non_finite_count:
        problems.append(f"{non_finite_count} physeme(s) with NaN or infinite values")
    fraction = out_of_bounds_count / len(records) if records else 0.0
    if fraction > validation.max_out_of_bounds_fraction:
        problems.append(
            f"{out_of_bounds_count} physeme(s) ({fraction:.1%}) beyond the residual bounds, "
            f"more than the {validation.max_out_of_bounds_fraction:.1%} allowed"
        )
    qualities = [r.quality for r in records if math.isfinite(r.quality)]
    physeme_set.report = {
        "ok": not problems,
        "problems": problems,
        "records": len(records),
        "covered": sorted(covered),
        "missing": missing,
        "lost_from_current": lost,
        "non_finite_count": non_finite_count,
        "non_finite": non_finite,
        "out_of_bounds_count": out_of_bounds_count,
        "out_of_bounds_fraction": fraction,
        "out_of_bounds": out_of_bounds,
        "mean_quality": float(np.mean(qualities)) if qualities else None,
        "bounds": validation.to_json(),
    }
    physeme_set.state = PhysemeSetState.FAILED if problems else PhysemeSetState.VALIDATED
    physeme_set.validated_at = utc_now()
    session.flush()
    return physeme_set


def switch_current(session: Session, set_id: int, *, keep: int = 3) -> SwitchResult:
    """Makes a validated set current, atomically, and retires sets beyond the last ``keep``.

    Inside the caller's transaction: the set that was current goes back to
    ``validated``, this set becomes ``current``, the pointer row is flipped by one
    upsert, and then every ``validated`` set older than the ``keep`` newest usable sets
    (validated or current) is ``retired`` and its records deleted; failed sets older
    than this one lose their records too (their reports stay). Readers see all of it
    at the commit, or none of it (see the module docs). Switching to the current set
    only retires.

    Args:
        session: The caller's session (flushed, not committed).
        set_id: A ``validated`` (or already ``current``) set; an older validated set
            rolls back to it.
        keep: How many usable sets to keep, the current one included (≥ 1).

    Returns:
        What changed.

    Raises:
        ValueError: ``keep`` < 1.
        NotFoundError: No such set.
        PhysemeSetStateError: The set is building, failed or retired.
    """
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    lock_physeme_sets(session)
    target = get_set(session, set_id)
    if target.state not in (PhysemeSetState.VALIDATED, PhysemeSetState.CURRENT):
        raise PhysemeSetStateError(
            f"physeme set {set_id} (version {target.version}) is {target.state}; "
            "only a validated set can become current"
        )
    now = utc_now()
    previous_id = session.scalar(
        select(PhysemeCurrent.set_id).where(PhysemeCurrent.id == _POINTER_ID)
    )
    if previous_id != target.id:
        # Old first, then new: the partial unique index checks row by row.
        session.execute(
            update(PhysemeSet)
            .where(PhysemeSet.state == PhysemeSetState.CURRENT, PhysemeSet.id != target.id)
            .values(state=PhysemeSetState.VALIDATED)
            .execution_options(synchronize_session=False)
        )
        session.execute(
            update(PhysemeSet)
            .where(PhysemeSet.id == target.id)
            .values(state=PhysemeSetState.CURRENT, switched_at=now)
            .execution_options(synchronize_session=False)
        )
        table = cast(Table, PhysemeCurrent.__table__)
        insert = (
            postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
        )
        statement = insert(table).values(id=_POINTER_ID, set_id=target.id, switched_at=now)
        session.execute(
            statement.on_conflict_do_update(
                index_elements=["id"], set_={"set_id": target.id, "switched_at": now}
            )
        )
    retired, pruned = _retire(session, current_id=target.id, keep=keep, now=now)
    session.flush()
    return SwitchResult(
        current=get_set(session, target.id),
        previous_id=previous_id if previous_id != target.id else None,
        retired_ids=retired,
        pruned_failed_ids=pruned,
    )


def _retire(
    session: Session, *, current_id: int, keep: int, now: Any
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    usable = list(
        session.execute(
            select(PhysemeSet.id, PhysemeSet.version)
            .where(PhysemeSet.state.in_([PhysemeSetState.VALIDATED, PhysemeSetState.CURRENT]))
            .order_by(PhysemeSet.version.desc())
        )
    )
    kept = {set_id for set_id, _ in usable[:keep]} | {current_id}
    retire = [set_id for set_id, _ in usable if set_id not in kept]
    current_version = session.scalar(select(PhysemeSet.version).where(PhysemeSet.id == current_id))
    pruned = [
        set_id
        for set_id, count in session.execute(
            select(PhysemeSet.id, func.count(PhysemeRecord.id))
            .join(PhysemeRecord, PhysemeRecord.set_id == PhysemeSet.id)
            .where(
                PhysemeSet.state == PhysemeSetState.FAILED,
                PhysemeSet.version < current_version,
            )
            .group_by(PhysemeSet.id)
        )
        if count
    ]
    doomed = retire + pruned
    if doomed:
        session.execute(
            delete(PhysemeRecord)
            .where(PhysemeRecord.set_id.in_(doomed))
            .execution_options(synchronize_session=False)
        )
    if retire:
        session.execute(
            update(PhysemeSet)
            .where(PhysemeSet.id.in_(retire))
            .values(state=PhysemeSetState.RETIRED, retired_at=now)
            .execution_options(synchronize_session=False)
        )
    return tuple(retire), tuple(pruned)
