"""Physeme sets: build → validate → switch, atomic for readers, keep-last-N, rebuilds.

Every test runs on SQLite and PostgreSQL (the ``engine`` fixture of this folder).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.align import Phone, write_timeline_json
from physeme.jobs import FrameStatus, JobState, transition
from physeme.physemes import (
    Inputs,
    Physeme,
    RebuildOptions,
    TakeInput,
    extract_all,
    extract_physemes,
    input_hash,
    inputs_from_store,
    load_current_physemes,
    rebuild,
)
from physeme.physemes.synthetic import synthetic_take
from physeme.store import (
    FrameRow,
    StoreSettings,
    create_job,
    make_engine,
    make_session_factory,
    upsert_frame_results,
)
from physeme.store.models import PhysemeRecord, PhysemeSet, PhysemeSetState, Take
from physeme.store.physemes import (
    PhysemeSetStateError,
    SetValidation,
    build_set,
    current_set,
    list_records,
    list_sets,
    load_current_records,
    phone_statistics,
    switch_current,
    validate_set,
)
from sqlalchemy import Engine, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

WORDS = {
    "seeping": [
        ("pau", 0.1),
        ("s", 0.1),
        ("iy", 0.15),
        ("p", 0.08),
        ("ih", 0.1),
        ("ng", 0.12),
    ],
    "grind": [
        ("g", 0.08),
        ("r", 0.08),
        ("ay", 0.2),
        ("n", 0.08),
        ("d", 0.06),
        ("pau", 0.1),
    ],
}
LENIENT = SetValidation(max_out_of_bounds_fraction=1.0)


def _physemes(prefix: str, repeat: int = 1) -> list[Physeme]:
    out: list[Physeme] = []
    for r in range(repeat):
        for word, phones in WORDS.items():
            take, timeline = synthetic_take(
                f"{prefix}/{word}-{r}", phones, muscles=4, seed=r
            )
            out.extend(extract_physemes(take, timeline).physemes)
    return out


def _new_set(session: Session, prefix: str, **kwargs: Any) -> PhysemeSet:
    physemes = kwargs.pop("physemes", None)
    physemes = _physemes(prefix) if physemes is None else physemes
    return build_set(
        session, physemes, input_hash=f"{prefix:0<64}"[:64], source="test", **kwargs
    )


def _current_set_made(
    sessions: sessionmaker[Session], prefix: str, keep: int = 3
) -> int:
    with sessions.begin() as session:
        built = _new_set(session, prefix)
        validate_set(session, built.id, LENIENT)
        switch_current(session, built.id, keep=keep)
        return built.id


def test_build_validate_switch_then_read_the_current_set(
    sessions: sessionmaker[Session],
) -> None:
    with sessions.begin() as session:
        assert current_set(session) is None and load_current_records(session) is None
        built = _new_set(session, "A", source_job_ids=[3, 1, 3])
        assert (built.version, built.state) == (1, PhysemeSetState.BUILDING)
        assert built.source_job_ids == [1, 3]
        assert (
            built.record_count == 12
            and built.take_count == 2
            and built.phone_count == 11
        )
        set_id = built.id
    with sessions.begin() as session:
        checked = validate_set(session, set_id, LENIENT)
        assert checked.state is PhysemeSetState.VALIDATED
        report = checked.report or {}
        assert report["ok"] and report["records"] == 12 and "zh" in report["missing"]
        assert current_set(session) is None  # validated is not current
    with sessions.begin() as session:
        result = switch_current(session, set_id)
        assert (
            result.current.state is PhysemeSetState.CURRENT
            and result.previous_id is None
        )
    with sessions() as session:
        loaded = load_current_physemes(session)
        assert loaded is not None
        physeme_set, physemes = loaded
        assert physeme_set.id == set_id and len(physemes) == 12
        original = _physemes("A")
        for got, want in zip(physemes, original, strict=True):
            assert (got.label, got.left, got.right, got.take) == (
                want.label,
                want.left,
                want.right,
                want.take,
            )
            np.testing.assert_array_equal(got.activations, want.activations)
            np.testing.assert_array_equal(
                got.head_angular_velocity, want.head_angular_velocity
            )
            assert got.quality == pytest.approx(want.quality)
        stats = {s.label: s for s in phone_statistics(session, set_id)}
        assert stats["pau"].count == 2
        assert stats["ay"].mean_duration_s == pytest.approx(0.2)
        assert stats["ay"].mean_quality == pytest.approx(1 / 1.5)


def test_a_failed_validation_leaves_the_current_set_alone(
    sessions: sessionmaker[Session],
) -> None:
    good = _current_set_made(sessions, "A")
    broken = _physemes("B")
    activations = broken[3].activations.copy()
    activations[2, 1] = np.nan
    broken[3] = dataclasses.replace(broken[3], activations=activations)
    with sessions.begin() as session:
        bad = _new_set(session, "B", physemes=broken)
        checked = validate_set(session, bad.id, LENIENT)
        assert checked.state is PhysemeSetState.FAILED
        report = checked.report or {}
        assert report["non_finite_count"] == 1
        assert report["non_finite"][0]["fields"] == ["activations"]
        bad_id = bad.id
    with (
        sessions.begin() as session,
        pytest.raises(PhysemeSetStateError, match="failed"),
    ):
        switch_current(session, bad_id)
    with sessions() as session:
        current = current_set(session)
        assert current is not None and current.id == good
        assert {s.state for s in list_sets(session)} == {
            PhysemeSetState.CURRENT,
            PhysemeSetState.FAILED,
        }


def test_coverage_and_residual_bounds_are_checked(
    sessions: sessionmaker[Session],
) -> None:
    _current_set_made(sessions, "A")
    fewer = [p for p in _physemes("B") if p.label is not Phone.AY]
    with sessions.begin() as session:
        lost = validate_set(session, _new_set(session, "B", physemes=fewer).id, LENIENT)
        assert lost.state is PhysemeSetState.FAILED
        assert (lost.report or {})["lost_from_current"] == ["ay"]
        strict = validate_set(
            session,
            _new_set(session, "C").id,
            dataclasses.replace(LENIENT, require_all_phones=True),
        )
        assert strict.state is PhysemeSetState.FAILED
        assert "required phone(s) missing" in (strict.report or {})["problems"][0]
        tight = SetValidation(max_residual_rms_mm=0.4, max_out_of_bounds_fraction=0.5)
        noisy = validate_set(session, _new_set(session, "D").id, tight)
        assert (
            noisy.state is PhysemeSetState.FAILED
        )  # every physeme has 0.5 mm > 0.4 mm
        assert (noisy.report or {})["out_of_bounds_count"] == 12
        empty = validate_set(session, _new_set(session, "E", physemes=[]).id, LENIENT)
        assert empty.state is PhysemeSetState.FAILED
        with pytest.raises(PhysemeSetStateError, match="building"):
            validate_set(session, empty.id)


def test_keep_last_n_retires_older_sets_and_deletes_their_records(
    sessions: sessionmaker[Session],
) -> None:
    ids = [_current_set_made(sessions, prefix, keep=2) for prefix in "ABCD"]
    with sessions() as session:
        states = {s.id: s.state for s in list_sets(session)}
        assert [states[i] for i in ids] == [
            PhysemeSetState.RETIRED,
            PhysemeSetState.RETIRED,
            PhysemeSetState.VALIDATED,
            PhysemeSetState.CURRENT,
        ]
        assert (
            list_records(session, ids[0]) == [] and list_records(session, ids[1]) == []
        )
        assert len(list_records(session, ids[2])) == 12
        assert [s.version for s in list_sets(session)] == [4, 3, 2, 1]
    with sessions.begin() as session:  # roll back to the previous version
        result = switch_current(session, ids[2], keep=2)
        assert result.previous_id == ids[3] and result.retired_ids == ()
    with sessions.begin() as session:
        with pytest.raises(PhysemeSetStateError, match="retired"):
            switch_current(session, ids[0])
        current = current_set(session)
        assert current is not None and current.id == ids[2]
        with pytest.raises(ValueError, match="keep"):
            switch_current(session, ids[2], keep=0)


def test_two_sets_can_never_both_be_marked_current(
    sessions: sessionmaker[Session],
) -> None:
    _current_set_made(sessions, "A")
    with sessions.begin() as session:
        other = _new_set(session, "B")
        other_id = other.id
    with pytest.raises(IntegrityError), sessions.begin() as session:
        session.execute(
            update(PhysemeSet)
            .where(PhysemeSet.id == other_id)
            .values(state=PhysemeSetState.CURRENT)
        )


def _reader_engine(engine: Engine) -> Engine:
    # SQLite readers begin deferred so they read beside the writer (WAL snapshots).
    return make_engine(
        engine.url, StoreSettings(sqlite_begin="deferred", sqlite_busy_timeout_s=10)
    )


def test_readers_see_the_old_or_the_new_complete_set_never_a_mix(
    engine: Engine, sessions: sessionmaker[Session]
) -> None:
    old_id = _current_set_made(sessions, "A")
    reader_engine = _reader_engine(engine)
    readers = make_session_factory(reader_engine)
    seen: list[tuple[int, int, frozenset[str]]] = []
    errors: list[BaseException] = []
    stop = threading.Event()

    def read() -> None:
        try:
            while not stop.is_set():
                with readers() as session:
                    loaded = load_current_records(session)
                    assert loaded is not None
                    physeme_set, records = loaded
                    prefixes = frozenset(r.take.split("/")[0] for r in records)
                    assert len(records) == physeme_set.record_count, "incomplete set"
                    seen.append((physeme_set.id, len(records), prefixes))
                    session.rollback()
                time.sleep(0.002)
        except BaseException as error:  # noqa: BLE001 (reported by the main thread)
            errors.append(error)

    thread = threading.Thread(target=read)
    thread.start()
    try:
        while not seen:
            time.sleep(0.01)
        big = _physemes("B", repeat=8)
        with sessions.begin() as session:
            new = build_set(session, big, input_hash="b" * 64, source="test")
            time.sleep(0.2)  # readers keep reading the old set meanwhile
            validate_set(session, new.id, LENIENT)
            new_id = new.id
        with sessions.begin() as session:
            switch_current(session, new_id, keep=1)  # flips and deletes the old records
            time.sleep(0.2)  # uncommitted: readers must still see all of the old set
        before = len(seen)
        deadline = time.monotonic() + 10
        while (not seen or seen[-1][0] != new_id or len(seen) < before + 3) and (
            time.monotonic() < deadline
        ):
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join(timeout=20)
        reader_engine.dispose()
    assert not errors, errors
    observed = {(set_id, count, prefixes) for set_id, count, prefixes in seen}
    assert observed <= {
        (old_id, 12, frozenset("A")),
        (new_id, len(big), frozenset("B")),
    }
    assert seen[0][0] == old_id and seen[-1][0] == new_id
    with sessions() as session:
        assert (
            session.scalar(
                select(func.count())
                .select_from(PhysemeRecord)
                .where(PhysemeRecord.set_id == old_id)
            )
            == 0
        )


def _inputs(prefix: str, *, scale: float = 1.0) -> Inputs:
    takes = []
    for word, phones in WORDS.items():
        take, timeline = synthetic_take(f"{prefix}/{word}", phones, muscles=4)
        take = dataclasses.replace(
            take, activations=np.clip(take.activations * scale, 0, 1)
        )
        takes.append(TakeInput(signals=take, timeline=timeline))
    return Inputs(takes=tuple(takes), source="test")


def test_rebuild_is_idempotent(sessions: sessionmaker[Session]) -> None:
    options = RebuildOptions(validation=LENIENT, keep=2)
    first = rebuild(sessions, _inputs("A"), options)
    assert (first.status, first.version, first.new_version) == ("switched", 1, True)
    assert first.physemes == 12
    again = rebuild(sessions, _inputs("A"), options)
    assert (again.status, again.set_id, again.new_version) == (
        "up_to_date",
        first.set_id,
        False,
    )
    assert again.input_hash == first.input_hash
    changed = rebuild(sessions, _inputs("A", scale=0.9), options)
    assert (changed.status, changed.version) == ("switched", 2)
    forced = rebuild(
        sessions, _inputs("A", scale=0.9), dataclasses.replace(options, force=True)
    )
    assert (forced.status, forced.version, forced.retired_ids) == (
        "switched",
        3,
        (first.set_id,),
    )
    strict = dataclasses.replace(
        options, validation=SetValidation(require_all_phones=True)
    )
    failed = rebuild(sessions, _inputs("A"), strict)
    assert (failed.status, failed.version, failed.new_version) == ("failed", 4, True)
    repeated = rebuild(sessions, _inputs("A"), strict)
    assert (repeated.status, repeated.version, repeated.new_version) == (
        "failed",
        4,
        False,
    )
    with sessions() as session:
        current = current_set(session)
        assert current is not None and current.version == 3


def test_a_rebuild_that_died_before_switching_is_resumed(
    sessions: sessionmaker[Session],
) -> None:
    options = RebuildOptions(validation=LENIENT)
    rebuild(sessions, _inputs("A"), options)
    inputs = _inputs("B")
    with sessions.begin() as session:  # built and validated, then the process died
        built = build_set(
            session,
            extract_all(inputs, options.extract)[0],
            input_hash=input_hash(inputs, options),
            source="test",
        )
        validate_set(session, built.id, LENIENT)
        built_id = built.id
    resumed = rebuild(sessions, inputs, options)
    assert (resumed.status, resumed.set_id, resumed.new_version) == (
        "switched",
        built_id,
        False,
    )
    with sessions() as session:
        assert [s.version for s in list_sets(session)] == [2, 1]


def test_rebuild_from_the_stores_completed_jobs(
    sessions: sessionmaker[Session], seeded: Any, tmp_path: Path
) -> None:
    rate = 120.0
    word = [("pau", 0.05), ("m", 0.08), ("aa", 0.1), ("pau", 0.1)]  # 40 frames: take-0
    take, timeline = synthetic_take("x", word, rate_hz=rate, muscles=4)
    assert take.frame_count >= 39
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="inverse-1",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
        )
        rows = []
        assert take.head_poses is not None and take.marker_rms_mm is not None
        for f in range(40):
            g = min(f, take.frame_count - 1)
            rows.append(
                FrameRow(
                    job_id=job.id,
                    take_id=seeded.take_ids[0],
                    frame=f,
                    status=FrameStatus.FAILED if f == 20 else FrameStatus.CONVERGED,
                    activations=take.activations[g],
                    jaw=take.jaw[g].astype(np.float64),
                    head_pose=take.head_poses[g],
                    marker_rms_mm=None if f == 20 else float(take.marker_rms_mm[g]),
                    marker_max_mm=None,
                    lm_iterations=3,
                    newton_iterations=9,
                    seconds=0.1,
                )
            )
        upsert_frame_results(session, rows)
        transition(job, JobState.RUNNING)
        transition(job, JobState.COMPLETED)
        job_id = job.id
    labels = tmp_path / "labels" / "session-1"
    labels.mkdir(parents=True)
    write_timeline_json(labels / "take-0.json", timeline)  # take-1 has no labels
    with sessions() as session:
        inputs = inputs_from_store(session, tmp_path / "labels")
    assert [t.signals.take for t in inputs.takes] == ["session-1/take-0"]
    assert inputs.job_ids == (job_id,)
    assert len(inputs.skipped) == 1 and "session-1/take-1" in inputs.skipped[0]
    outcome = rebuild(sessions, inputs, RebuildOptions(validation=LENIENT))
    assert outcome.status == "switched" and outcome.physemes == 4
    with sessions() as session:
        loaded = load_current_physemes(session)
        assert loaded is not None
        physeme_set, physemes = loaded
        assert physeme_set.source == "store" and physeme_set.source_job_ids == [job_id]
        assert {p.take_id for p in physemes} == {seeded.take_ids[0]}
        aa = physemes[2]
        assert aa.label is Phone.AA and 0 < aa.failed_fraction < 1
        assert aa.has_head_motion
    again = rebuild(sessions, inputs, RebuildOptions(validation=LENIENT))
    assert again.status == "up_to_date"


def test_rebuild_reads_the_labels_stored_with_the_takes(
    sessions: sessionmaker[Session], seeded: Any, tmp_path: Path
) -> None:
    word = [("pau", 0.05), ("m", 0.08), ("aa", 0.1), ("pau", 0.1)]
    take, timeline = synthetic_take("x", word, rate_hz=120.0, muscles=4)
    with sessions.begin() as session:
        job, _ = create_job(
            session,
            idempotency_key="inverse-stored-labels",
            kind="inverse",
            model_id=seeded.model_id,
            take_ids=seeded.take_ids,
        )
        upsert_frame_results(
            session,
            [
                FrameRow(
                    job_id=job.id, take_id=seeded.take_ids[0], frame=f,
                    status=FrameStatus.CONVERGED,
                    activations=take.activations[min(f, take.frame_count - 1)],
                    jaw=take.jaw[min(f, take.frame_count - 1)].astype(np.float64),
                    head_pose=None, marker_rms_mm=0.5, marker_max_mm=None,
                    lm_iterations=3, newton_iterations=9, seconds=0.1,
                )
                for f in range(40)
            ],
        )  # fmt: skip
        transition(job, JobState.RUNNING)
        transition(job, JobState.COMPLETED)
        stored = session.get(Take, seeded.take_ids[0])
        assert stored is not None
        stored.phones = timeline.model_dump(mode="json")
    with sessions() as session:
        inputs = inputs_from_store(session)
    (only,) = inputs.takes
    assert only.signals.take == "session-1/take-0" and only.timeline == timeline
    # A labels folder overrides what is stored (a hand correction).
    corrected = synthetic_take(
        "x", [("pau", 0.06), ("m", 0.07), ("aa", 0.1), ("pau", 0.1)]
    )[1]
    (tmp_path / "labels").mkdir()
    write_timeline_json(tmp_path / "labels" / "take-0.json", corrected)
    with sessions() as session:
        (overridden,) = inputs_from_store(session, tmp_path / "labels").takes
    assert overridden.timeline == corrected
