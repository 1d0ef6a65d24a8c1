"""What one attempt at a shard needs, read from the store: a :class:`ShardTask`.

A task is plain data (numpy arrays and numbers, picklable), so the same object goes to a
local worker thread or to a Ray actor on another machine. It is built from the shard's
row, its take's marker arrays and the job's options by :func:`prepare_shard_task`.

Resuming: a shard that has committed frames before (a retried attempt) does not solve
them again. Its task starts right after the last committed frame that has a usable
result, warm-started from that frame's (activations, jaw) as the store keeps them (the
worker re-solves the equilibrium for it). Committed frames after that one (failed frames
at the end of the previous attempt) are solved again as burn-in and not re-committed.
A shard with nothing committed solves from ``solve_start`` (its planned burn-in) cold.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.orm import Session

from physeme.capture.arrays import read_take_arrays
from physeme.jobs.states import FrameStatus
from physeme.model.bundle import read_bundle
from physeme.store.models import FrameResult, Job, Shard
from physeme.v1 import worker_pb2 as pb

#: Job options (``Job.options``, see the REST schema ``JobOptions``) → InverseSettings.
#: ``InverseSettings.contact`` of a job with the ``contact`` option: lip on lip and
#: lips on the derived teeth, the worker's default stiffness and depth.
INVERSE_CONTACT: dict[str, Any] = {"self_contact": True, "teeth": True}

#: ``InverseSettings.jacobian_policy`` of each ``jacobian`` option.
JACOBIAN_POLICY_OF_OPTION: dict[str, str] = {
    "exact": "EXACT",
    "once": "ONCE_PER_FRAME",
    "reuse": "REUSE_ACROSS_FRAMES",
}

_SETTING_OF_OPTION = {
    "temporal_weight": "temporal_activation_weight",
    "activation_weight": "small_activation_weight",
    "jaw_prior_weight": "jaw_prior_weight",
    "max_lm_iterations": "max_lm_iterations",
}


@dataclass(frozen=True)
class WarmStart:
    """The state a resumed shard starts from: a committed frame's solution.

    Attributes:
        frame: The committed frame it comes from.
        activations: Shape (muscle_count,), each in its muscle's range ([0, 1]; [−t, 1 − t] for a resting tone t).
        jaw: Shape (3,): opening (rad), left and right slide (m).
    """

    frame: int
    activations: npt.NDArray[np.float64]
    jaw: npt.NDArray[np.float64]


@dataclass(frozen=True)
class ShardTask:
    """One attempt at one shard: everything a worker needs, nothing from the store.

    Attributes:
        job_id: The job.
        shard_id: The shard.
        take_id: The take the frames belong to.
        attempt: Which attempt this is (1 for the first claim).
        holder: The worker id the shard is claimed under (commits must name it).
        model_path: The model bundle (directory or model.pb), on the worker's file system.
        first_frame: First frame solved, absolute in the take.
        commit_start: First frame committed; those before it are burn-in.
        end: One past the last frame.
        markers_m: (end - first_frame) × markers × 3, float64, metres, in the model's
            marker order; NaN = missing.
        settings: ``InverseSettings`` fields (names of the protobuf message).
        warm_start: The committed frame to resume from, or None (cold start).
        reply_timeout_s: Longest wait for one frame's reply before the worker is
            declared hung (killed, and the attempt retried).
        include_states: Ask the worker for each frame's state (its equilibrium at
            the solution, InverseFrame.state; :class:`ShardEnd` keeps the last one).
    """

    job_id: int
    shard_id: int
    take_id: int
    attempt: int
    holder: str
    model_path: str
    first_frame: int
    commit_start: int
    end: int
    markers_m: npt.NDArray[np.float64] = field(repr=False)
    settings: dict[str, Any] = field(default_factory=dict)
    warm_start: WarmStart | None = None
    reply_timeout_s: float = 600.0
    include_states: bool = False

    @property
    def frame_count(self) -> int:
        """Frames the worker solves: ``end - first_frame``."""
        return self.end - self.first_frame

    @property
    def commit_frames(self) -> int:
        """Frames this attempt commits: ``end - commit_start``."""
        return self.end - self.commit_start

    def request(self) -> pb.InvertShard:
        """The ``InvertShard`` request of this task."""
        markers = np.ascontiguousarray(self.markers_m, dtype="<f8")
        newton = self.settings.get("newton") or {}
        settings = pb.InverseSettings(
            **{k: v for k, v in self.settings.items() if k not in ("newton", "contact")},
            newton=pb.NewtonSettings(**newton),
        )
        if self.settings.get("contact") is not None:
            settings.contact.CopyFrom(pb.ContactSettings(**self.settings["contact"]))
        request = pb.InvertShard(
            first_frame=self.first_frame,
            frame_count=self.frame_count,
            marker_count=int(markers.shape[1]),
            markers=markers.tobytes(),
            settings=settings,
            commit_start=self.commit_start,
            include_states=self.include_states,
        )
        if self.warm_start is not None:
            request.warm_start.CopyFrom(
                pb.SimulationState(
                    activations=[float(v) for v in self.warm_start.activations],
                    jaw=[float(v) for v in self.warm_start.jaw],
                )
            )
        return request


def inverse_settings(options: dict[str, Any]) -> dict[str, Any]:
    """Maps a job's options to ``InverseSettings`` fields (absent options: worker defaults)."""
    settings: dict[str, Any] = {
        setting: options[option]
        for option, setting in _SETTING_OF_OPTION.items()
        if options.get(option) is not None
    }
    newton: dict[str, Any] = {}
    if options.get("max_newton_iterations") is not None:
        newton["max_iterations"] = int(options["max_newton_iterations"])
    if options.get("equilibrium_tolerance_n") is not None:
        newton["absolute_tolerance"] = float(options["equilibrium_tolerance_n"])
    if newton:
        settings["newton"] = newton
    if options.get("contact"):
        settings["contact"] = INVERSE_CONTACT
    if options.get("jacobian") is not None:
        settings["jacobian_policy"] = JACOBIAN_POLICY_OF_OPTION[str(options["jacobian"])]
    return settings


@functools.lru_cache(maxsize=16)
def _model_marker_names(model_path: str, content_hash: str) -> tuple[str, ...]:
    # Keyed by the hash too, so a bundle rebuilt at the same path is read again.
    del content_hash
    return tuple(read_bundle(Path(model_path)).marker_names)


@functools.lru_cache(maxsize=8)
def _take_markers_m(take_path: str, marker_names: tuple[str, ...]) -> npt.NDArray[np.float64]:
    take, _ = read_take_arrays(take_path)
    lookup = {name: i for i, name in enumerate(take.marker_names)}
    positions = np.full((take.n_frames, len(marker_names), 3), np.nan)
    for column, name in enumerate(marker_names):
        if name in lookup:  # a model marker the capture lacks stays missing (NaN)
            positions[:, column] = take.positions[:, lookup[name]]
    positions *= 1e-3  # the store keeps millimetres; the worker speaks metres
    positions.setflags(write=False)
    return positions


def take_markers_m(take_path: str, marker_names: tuple[str, ...]) -> npt.NDArray[np.float64]:
    """A take's markers in metres, columns in ``marker_names`` order (missing → NaN).

    Returns:
        frames × len(marker_names) × 3, float64, metres, read-only (cached).
    """
    return _take_markers_m(str(take_path), tuple(marker_names))


def resume_point(session: Session, shard: Shard) -> tuple[int, WarmStart | None]:
    """Where an attempt at ``shard`` starts solving, and from which committed state.

    Returns:
        ``(first_frame, warm_start)``: after the last usable committed frame of the
        shard, warm-started from it; else ``(shard.solve_start, None)``.
    """
    row = session.scalars(
        select(FrameResult)
        .where(
            FrameResult.job_id == shard.job_id,
            FrameResult.take_id == shard.take_id,
            FrameResult.frame >= shard.commit_start,
            FrameResult.frame < shard.end,
            FrameResult.status != FrameStatus.FAILED,
        )
        .order_by(FrameResult.frame.desc())
        .limit(1)
    ).first()
    if row is None:
        return shard.solve_start, None
    warm = WarmStart(
        frame=row.frame,
        activations=row.activations_array().astype(np.float64),
        jaw=row.jaw_array(),
    )
    return row.frame + 1, warm


def prepare_shard_task(
    session: Session, shard: Shard, *, reply_timeout_s: float = 600.0
) -> ShardTask | None:
    """The task of a claimed shard's current attempt.

    Args:
        session: A session the shard is attached to.
        shard: A shard just claimed (running, ``worker_id`` set).
        reply_timeout_s: See :attr:`ShardTask.reply_timeout_s`.

    Returns:
        The task; None if every frame of the shard is already committed (complete it).

    Raises:
        BundleError, CaptureError: The model or the take's arrays cannot be read.
    """
    job: Job = shard.job
    resume = shard.resume_frame
    if resume >= shard.end:
        return None
    first, warm = resume_point(session, shard)
    names = _model_marker_names(job.model.path, job.model.content_hash)
    markers = take_markers_m(shard.take.path, names)
    if markers.shape[0] < shard.end:
        raise ValueError(
            f"take {shard.take_id} has {markers.shape[0]} frames of markers, "
            f"shard {shard.id} needs {shard.end}"
        )
    return ShardTask(
        job_id=shard.job_id,
        shard_id=shard.id,
        take_id=shard.take_id,
        attempt=shard.attempts,
        holder=shard.worker_id or "",
        model_path=job.model.path,
        first_frame=first,
        commit_start=resume,
        end=shard.end,
        markers_m=markers[first : shard.end],
        settings=inverse_settings(dict(job.options or {})),
        warm_start=warm,
        reply_timeout_s=reply_timeout_s,
    )
