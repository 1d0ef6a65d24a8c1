"""Where a rebuild's inputs come from: the store's completed jobs, or a folder of files.

**Store** (:func:`inputs_from_store`): the frame results of every completed ``inverse``
job, per take the newest completed job that solved it, with the phone labels the take
was imported with (``physeme capture import`` reads ``<take>.TextGrid|.json|.lab``
beside each marker file). A labels folder may override them (hand corrections):
``LABELS/<capture>/<take>.<ext>`` or ``LABELS/<take>.<ext>``, ``ext`` one of ``json``,
``TextGrid``, ``lab`` (anything :func:`physeme.align.read_timeline` reads). A take
without labels is skipped and reported. ``FrameResult.head_pose`` is read as the
head's pose (head → world), metres.

**Folder** (:func:`inputs_from_directory`): per take ``NAME.npz`` with the arrays below
and ``NAME.<ext>`` with its phones; :func:`write_take_npz` writes the arrays.

``NAME.npz`` arrays: ``activations`` (frames, muscles) float32; ``jaw`` (frames, 3);
``rate_hz`` scalar; optional ``head_poses`` (frames, 4, 4) float64 head → world, metres;
optional ``marker_rms_mm`` (frames,) float64 (NaN: unknown); optional ``status``
(frames,) strings (``converged``, ``not_converged``, ``failed``).
"""

from __future__ import annotations

import dataclasses
import logging
import zipfile
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from physeme.align.errors import LabelError, UnknownPhoneError
from physeme.align.files import LABEL_SUFFIXES, read_timeline
from physeme.align.phones import PhoneTimeline
from physeme.jobs.states import FrameStatus, JobState
from physeme.physemes.errors import PhysemeInputError
from physeme.physemes.extract import TakeSignals
from physeme.store.models import FrameResult, Job, Take, job_takes

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class TakeInput:
    """One take to cut: its per-frame solution, its phones and the job that solved it."""

    signals: TakeSignals
    timeline: PhoneTimeline
    job_id: int | None = None


@dataclasses.dataclass(frozen=True)
class Inputs:
    """Everything a rebuild reads.

    Attributes:
        takes: The takes, sorted by name.
        source: Where they came from, in words.
        skipped: Takes that could not be used, with why (e.g. no labels).
    """

    takes: tuple[TakeInput, ...]
    source: str
    skipped: tuple[str, ...] = ()

    @property
    def job_ids(self) -> tuple[int, ...]:
        """The jobs whose results were read, sorted."""
        return tuple(sorted({t.job_id for t in self.takes if t.job_id is not None}))


def _find_labels(folder: Path, stems: list[str]) -> Path | None:
    for stem in stems:
        for suffix in LABEL_SUFFIXES:
            candidate = folder / f"{stem}{suffix}"
            if candidate.is_file():
                return candidate
    return None


def _read_labels(path: Path) -> PhoneTimeline:
    try:
        return read_timeline(path)
    except (LabelError, UnknownPhoneError) as err:
        raise PhysemeInputError(str(err)) from None


def write_take_npz(path: Path | str, signals: TakeSignals) -> None:
    """Writes a take's arrays in the folder format (see the module docs)."""
    arrays: dict[str, np.ndarray] = {
        "activations": np.asarray(signals.activations, dtype=np.float32),
        "jaw": np.asarray(signals.jaw, dtype=np.float64),
        "rate_hz": np.asarray(signals.rate_hz, dtype=np.float64),
    }
    if signals.head_poses is not None:
        arrays["head_poses"] = np.asarray(signals.head_poses, dtype=np.float64)
    if signals.marker_rms_mm is not None:
        arrays["marker_rms_mm"] = np.asarray(signals.marker_rms_mm, dtype=np.float64)
    if signals.status is not None:
        arrays["status"] = np.array([FrameStatus(s).value for s in signals.status])
    np.savez(Path(path), **arrays)  # type: ignore[arg-type]


def read_take_npz(path: Path | str, take: str | None = None) -> TakeSignals:
    """Reads a take's arrays written in the folder format.

    Raises:
        PhysemeInputError: The file is missing, not an npz, or lacks a required array.
    """
    path = Path(path)
    name = take if take is not None else path.stem
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("activations", "jaw", "rate_hz") if k not in data]
            if missing:
                raise PhysemeInputError(f"{path}: missing array(s) {', '.join(missing)}")
            status = (
                tuple(FrameStatus(str(s)) for s in data["status"]) if "status" in data else None
            )
            return TakeSignals(
                take=name,
                rate_hz=float(data["rate_hz"]),
                activations=np.asarray(data["activations"], dtype=np.float32),
                jaw=np.asarray(data["jaw"], dtype=np.float32),
                head_poses=(
                    np.asarray(data["head_poses"], dtype=np.float64)
                    if "head_poses" in data
                    else None
                ),
                marker_rms_mm=(
                    np.asarray(data["marker_rms_mm"], dtype=np.float64)
                    if "marker_rms_mm" in data
                    else None
                ),
                status=status,
            )
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise PhysemeInputError(f"{path}: cannot read take arrays: {err}") from None


def inputs_from_directory(folder: Path | str) -> Inputs:
    """Every ``NAME.npz`` of a folder with its ``NAME.<ext>`` phone labels.

    Raises:
        PhysemeInputError: The folder has no takes, a take has no labels, or a file is bad.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise PhysemeInputError(f"{folder}: not a folder")
    takes = []
    for npz in sorted(folder.glob("*.npz")):
        labels = _find_labels(folder, [npz.stem])
        if labels is None:
            raise PhysemeInputError(
                f"{npz}: no phone labels beside it ({npz.stem}.json, .TextGrid or .lab)"
            )
        takes.append(TakeInput(signals=read_take_npz(npz), timeline=_read_labels(labels)))
    if not takes:
        raise PhysemeInputError(f"{folder}: no takes (*.npz) found")
    return Inputs(takes=tuple(takes), source=f"directory {folder.resolve()}")


def inputs_from_store(session: Session, labels: Path | str | None = None) -> Inputs:
    """The frame results of the completed inverse jobs, with their takes' phone labels.

    Per take, the newest completed job (by finish time, then id) that solved it is read.
    Frames it has no result for count as failed (zero activations).

    Args:
        session: The caller's session (read only).
        labels: A labels folder (see the module docs) whose files take precedence over
            the labels stored with the takes (e.g. corrected by hand); None: the stored
            labels only.

    Returns:
        The takes that have labels; the others are in ``skipped``.
    """
    folder = None if labels is None else Path(labels)
    jobs = session.scalars(
        select(Job)
        .where(Job.kind == "inverse", Job.state == JobState.COMPLETED)
        .order_by(Job.finished_at.desc(), Job.id.desc())
    ).all()
    newest: dict[int, int] = {}
    for job in jobs:
        for take_id in session.scalars(
            select(job_takes.c.take_id).where(job_takes.c.job_id == job.id)
        ):
            newest.setdefault(take_id, job.id)
    takes: list[TakeInput] = []
    skipped: list[str] = []
    for take_id, job_id in newest.items():
        take = session.get(Take, take_id)
        if take is None:
            continue
        name = f"{take.capture.name}/{take.name}"
        path = (
            None
            if folder is None
            else _find_labels(folder / take.capture.name, [take.name])
            or _find_labels(folder, [take.name])
        )
        if path is not None:
            timeline = _read_labels(path)
        elif take.phones is not None:
            timeline = PhoneTimeline.model_validate(take.phones)
        else:
            where = "stored with it" + ("" if folder is None else f" or in {folder}")
            skipped.append(f"{name}: no phone labels {where}")
            _log.warning("take %s: no phone labels %s, skipped", name, where)
            continue
        signals = _signals_from_results(session, job_id, take, name)
        if signals is None:
            skipped.append(f"{name}: job {job_id} has no frame results for it")
            continue
        takes.append(TakeInput(signals=signals, timeline=timeline, job_id=job_id))
    takes.sort(key=lambda t: t.signals.take)
    return Inputs(takes=tuple(takes), source="store", skipped=tuple(sorted(skipped)))


def _signals_from_results(
    session: Session, job_id: int, take: Take, name: str
) -> TakeSignals | None:
    results = session.scalars(
        select(FrameResult)
        .where(FrameResult.job_id == job_id, FrameResult.take_id == take.id)
        .order_by(FrameResult.frame)
    ).all()
    if not results:
        return None
    frames = max(take.frame_count, results[-1].frame + 1)
    muscles = int(results[0].activations_array().shape[0])
    activations = np.zeros((frames, muscles), dtype=np.float32)
    jaw = np.zeros((frames, 3), dtype=np.float32)
    poses = np.full((frames, 4, 4), np.nan)
    rms = np.full(frames, np.nan)
    status = [FrameStatus.FAILED] * frames
    any_pose = False
    for result in results:
        f = result.frame
        activations[f] = result.activations_array()
        jaw[f] = result.jaw_array()
        pose = result.head_pose_array()
        if pose is not None:
            poses[f] = pose
            any_pose = True
        if result.marker_rms_mm is not None:
            rms[f] = result.marker_rms_mm
        status[f] = FrameStatus(result.status)
    return TakeSignals(
        take=name,
        rate_hz=take.rate_hz,
        activations=activations,
        jaw=jaw,
        head_poses=poses if any_pose else None,
        marker_rms_mm=rms,
        status=tuple(status),
        take_id=take.id,
    )
