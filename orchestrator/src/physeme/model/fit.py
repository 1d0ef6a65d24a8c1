"""Fitting one static face shape with the physics: ``physeme model fit-shape``.

:func:`fit_shape` takes a model imported from ICT-FaceKit (its markers are named
``ict_<vertex id>``, :mod:`physeme.model.ict`) and any mesh with the ICT topology (an
expression shape): the marker targets are that mesh's vertices at the markers' ids.
The shape is already in the head frame (ICT expression shapes keep the skull still),
so the model has no rigid markers and the worker takes the targets as they are. One
``InvertShard`` solves muscle activations and the jaw (opening and condyle slides)
from the rest state (or through a continuation, ``stages``: fractions of the way to
the target, each frame warm-started from the one before; only the last is the fit);
a ``Forward`` at the solution, started from the inverse's final state, gives the
fitted markers and skin: the equilibrium the inverse found, to the forward solve's
tighter tolerance. (The flesh can have more than one equilibrium at the same
activations: the inverse's state follows from the rest state through its
Levenberg–Marquardt iterates, each warm-started from the one before, a quasistatic
path; a forward solve from rest may settle elsewhere. On ICT's mouthSmile_L at 27k
tets, with trial equilibria started at their first-order predictions, the free cheek
between the jaws, left of the mouth, sat up to 7.5 mm apart between the two, the skin
markers up to 1.5 mm, explained 0.842 against 0.819; started at the last iterate
(:data:`DEFAULT_SETTINGS`) they agree, 0.838 and 0.836.)
Reported:

* ``rms_mm``: RMS over the markers of |fit − target| (3-D distance);
* ``displacement_rms_mm``: RMS of |target − neutral| (how far the shape moves them);
* ``explained``: 1 − rms_mm / displacement_rms_mm (1 = perfect, 0 = no better than
  staying neutral);
* ``from_rest``: the same two at the equilibrium a forward solve from the rest state
  reaches at the fitted activations and jaw;
* the activations, the jaw, the solver's status and iterations;

and a PNG: the target, the fit, and the per-marker error. :func:`fit_shapes` fits
several targets in turn with one worker, a target that cannot be fitted reported
(:class:`FailedFit`) while the others go on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.jobs.shard_run import EndKind, ShardEnd, iter_shard
from physeme.jobs.slots import ModelWorker
from physeme.jobs.tasks import ShardTask
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.model.ict import (
    NEUTRAL_MESH,
    IctError,
    marker_vertex_ids,
    read_obj,
    read_obj_vertices,
)
from physeme.settings import WorkerSettings
from physeme.store.results import FrameRow
from physeme.v1 import worker_pb2 as pb
from physeme.worker.forward import build_forward_request, run_forward

FloatArray = npt.NDArray[np.float64]

#: InverseSettings of a single static shape. There is no previous frame, so the
#: temporal terms only pull toward the rest state: keep them negligible (the worker
#: reads 0 as "default", hence tiny values). The marker RMS bound is off: a poor fit
#: is reported with its numbers, not refused.
DEFAULT_SETTINGS: dict[str, Any] = {
    "temporal_activation_weight": 1e-9,
    "temporal_jaw_weight": 1e-9,
    "small_activation_weight": 1e-3,
    "jaw_prior_weight": 1e-6,
    # Fits that stop at this cap are at their optimum: with 100, mouthStretch_L
    # converged after 97 steps at the same explained (0.803) and mouthPucker after 54
    # (0.828, the same), at 2.3x and 1.1x the time (27k tets).
    "max_lm_iterations": 40,
    # From the rest state the cost falls by orders of magnitude; a step the trust
    # region shortened after a rejected one may lower it by under the worker's 1e-3,
    # which stopped a pucker after 2 LM steps at explained 0.46 (restarted: 0.76; with
    # 1e-6: 0.77, and the table's pucker 0.80 instead of 0.78). The stop is then the
    # stationarity test on the free coordinates, or the cap: most shapes now reach the
    # cap (not_converged), explaining within 0.003 of where 1e-3 stopped them after
    # ~20 steps (mouthPress_L 0.022 more), at up to 1.5x the time.
    "function_tolerance": 1e-6,
    # Trial equilibria start at the last accepted iterate, not at the first-order
    # prediction: far from rest the prediction can land Newton on another equilibrium
    # (the flesh has several, fit.py's opening), the cost jumps and LM stalls. With the
    # mentalis at 2x its stress, mouthStretch_L stopped after 10 steps at 0.531 mm
    # (trust region collapsed, "parameter tolerance"); unpredicted it converged after
    # 26 at 0.428. On the default model (27k tets) the fits converge in 16-26 steps
    # instead of stopping at the cap, explaining as much or more (mouthPress_L 0.748
    # against 0.746, mouthLowerDown_L 0.812 against 0.808, mouthUpperUp_L 0.782
    # against 0.777, mouthSmile_L 0.838, the same) and the smile's equilibrium from
    # rest agrees with the inverse's (0.836 against 0.806).
    "start_trials_at_last_iterate": True,
    "max_marker_rms_mm": 1e4,
    # One shape far from the rest state: the Jacobian changes along the way.
    "jacobian_policy": "EXACT",
    # The equilibria to 0.02 N (the inverse's default, 0.25 N, is marker accuracy for
    # a capture's frames): at 0.25 N the inverse reads the markers off equilibria the
    # final forward solve moves by up to 0.04 mm RMS (mouthPucker 0.033, jawLeft
    # 0.025; a shape the model made, 0.032 against 0.073), and it optimizes those.
    # Measured at 27k tets (the ten shapes of the note), 0.25 N | 0.02 N: jawOpen
    # 0.928 | 0.940, mouthPucker 0.882 | 0.884, mouthSmile_L 0.860 | 0.861,
    # mouthStretch_L 0.851 | 0.834 (another equilibrium of the cheek), cheekPuff_L
    # 0.886 | 0.895, mouthFrown_L 0.901 | 0.901, mouthLowerDown_L 0.854 | 0.866,
    # mouthPress_L 0.840 | 0.839, mouthUpperUp_L 0.825 | 0.830, jawLeft 0.910 |
    # 0.917; mean 0.874 | 0.877, in about the same time (805 s for the ten against
    # 786), the inverse's and the reported RMS within 0.004 mm.
    "newton": {"absolute_tolerance": 0.02, "relative_tolerance": 1e-6},
}


def _rms_mm(a: FloatArray, b: FloatArray) -> float:
    """RMS over the markers (rows) of the 3-D distance |a − b|."""
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


#: A target whose markers move less than this RMS (mm) from the neutral moves none:
#: the neutral mesh read back differs from the model's markers by ~1e-14 mm of
#: rounding, and 1 − rms/displacement of that is noise, not a measure.
STILL_RMS_MM = 1e-9


def _explained(rms_mm: float, displacement_rms_mm: float) -> float:
    """1 − rms / displacement (NaN for a shape that moves no marker)."""
    if displacement_rms_mm <= STILL_RMS_MM:
        return float("nan")
    return 1.0 - rms_mm / displacement_rms_mm


def _finite_or_none(value: float) -> float | None:
    """JSON has no NaN: a measure that does not exist is null."""
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class ShapeFit:
    """The fit of one target shape (lengths in mm)."""

    target: Path
    model: Path
    rms_mm: float
    max_error_mm: float
    displacement_rms_mm: float
    explained: float
    activations: dict[str, float]
    jaw_opening_deg: float
    jaw_slide_mm: tuple[float, float]
    status: str
    lm_iterations: int
    inverse_rms_mm: float | None
    #: The markers' RMS error (mm) at the equilibrium a forward solve reaches from the
    #: rest state at the same activations and jaw (``rms_mm`` is the inverse's own).
    from_rest_rms_mm: float
    seconds: float
    target_markers_mm: FloatArray
    fit_markers_mm: FloatArray
    neutral_markers_mm: FloatArray
    fit_nodes_mm: FloatArray
    #: Every vertex of the target mesh (with the added shapes), ICT order.
    target_vertices_mm: FloatArray
    png: Path | None = None
    #: Shapes whose displacements were added to the target (combined_target_mm).
    added: tuple[Path, ...] = ()
    #: The combination's weight (combined_target_mm).
    weight: float = 1.0
    #: The markers' names, in the order of the marker arrays.
    marker_names: tuple[str, ...] = ()

    @property
    def from_rest_explained(self) -> float:
        """``explained`` at the equilibrium reached from the rest state."""
        return _explained(self.from_rest_rms_mm, self.displacement_rms_mm)

    def marker_errors(self) -> list[dict[str, Any]]:
        """Each marker's error (fit vs target) and how far the target moved it from the
        neutral (mm), the worst first: where the model falls short."""
        error = np.linalg.norm(self.fit_markers_mm - self.target_markers_mm, axis=1)
        moved = np.linalg.norm(self.target_markers_mm - self.neutral_markers_mm, axis=1)
        names = self.marker_names or tuple(f"#{i}" for i in range(len(error)))
        return [
            {"name": names[i], "error_mm": float(error[i]), "moved_mm": float(moved[i])}
            for i in np.argsort(-error, kind="stable")
        ]

    def summary(self) -> dict[str, Any]:
        """The numbers, JSON-ready."""
        return {
            "target": str(self.target),
            "added": [str(p) for p in self.added],
            "weight": self.weight,
            "model": str(self.model),
            "rms_mm": self.rms_mm,
            "max_error_mm": self.max_error_mm,
            "displacement_rms_mm": self.displacement_rms_mm,
            "explained": _finite_or_none(self.explained),
            "status": self.status,
            "lm_iterations": self.lm_iterations,
            "inverse_rms_mm": self.inverse_rms_mm,
            "from_rest": {
                "rms_mm": self.from_rest_rms_mm,
                "explained": _finite_or_none(self.from_rest_explained),
            },
            "jaw": {
                "opening_deg": self.jaw_opening_deg,
                "slide_left_mm": self.jaw_slide_mm[0],
                "slide_right_mm": self.jaw_slide_mm[1],
            },
            "activations": self.activations,
            "markers": len(self.target_markers_mm),
            "marker_errors": self.marker_errors(),
            "seconds": self.seconds,
            "png": str(self.png) if self.png is not None else None,
        }


def combined_target_mm(target: Path, added: Sequence[Path] = (), weight: float = 1.0) -> FloatArray:
    """The vertices (mm) of ``target`` with the displacements of the ``added`` shapes,
    the whole displacement from the neutral at ``weight``.

    How a blendshape rig combines expressions: neutral + weight · (target − neutral +
    Σ (shape − neutral)), the neutral being the ICT folder's generic_neutral_mesh.obj
    beside each shape. ICT-FaceKit's mouthClose, like ARKit's, is made to be used over
    jawOpen: alone it lifts the lower lip through the upper teeth. A rig seldom drives
    a shape at 1: ``weight`` 0.3 of jawOpen with mouthClose is a mouth closed over a jaw
    opened a third of the way (the lower incisors ~10 mm down).

    Raises:
        IctError: a mesh is unreadable or not ICT topology, an added shape (or, with a
            weight other than 1, the target) has no neutral beside it, or the weight is
            not a finite number in (0, 1].
    """
    if not (math.isfinite(weight) and 0.0 < weight <= 1.0):
        raise IctError(f"the shape's weight must lie in (0, 1], not {weight}")
    vertices = read_obj_vertices(target)
    neutrals: dict[Path, FloatArray] = {}  # One read per folder.

    def neutral_beside(shape: Path) -> FloatArray:
        neutral = shape.parent / NEUTRAL_MESH
        if neutral not in neutrals:
            if not neutral.is_file():
                raise IctError(
                    f"{shape}: no {NEUTRAL_MESH} beside it to take its displacement from"
                )
            neutrals[neutral] = read_obj_vertices(neutral)
        return neutrals[neutral]

    for shape in added:
        vertices = vertices + read_obj_vertices(shape) - neutral_beside(shape)
    if weight != 1.0:
        neutral = neutral_beside(target)
        vertices = neutral + weight * (vertices - neutral)
    return vertices


def target_markers_mm(model: ModelBundle, vertices: FloatArray, target: Path) -> FloatArray:
    """The marker targets (M × 3 mm, model marker order) read off the vertices (mm) of
    an ICT-topology mesh (:func:`combined_target_mm`; ``target`` names it in errors).

    Raises:
        IctError: the model's markers are not ICT vertex markers.
        PhysemeError: the mesh lacks a marker's vertex.
    """
    ids = marker_vertex_ids(model.marker_names)
    if ids.max(initial=-1) >= len(vertices):
        raise PhysemeError(f"{target}: has no vertex {int(ids.max())} (a marker's id)")
    result: FloatArray = vertices[ids]
    return result


#: The continuation of a fit: the solve goes through these fractions of the way from
#: the neutral markers to the target, each frame warm-started from the one before
#: (the last one, the target itself, is the fit); a repeated 1.0 restarts
#: Levenberg–Marquardt where the run before stopped. The default solves the target
#: straight from the rest state: ``(0.5, 1.0, 1.0)`` changed ``explained`` by under
#: 0.002 on mouthSmile_L and mouthPucker and by +0.01 on jawOpen and mouthClose, at
#: 1.2–3.3× the time (mouthClose: 14 min instead of 4 on a loaded machine).
DEFAULT_STAGES: tuple[float, ...] = (1.0,)


def _check_stages(stages: tuple[float, ...]) -> None:
    if not stages or stages[-1] != 1.0 or not all(0.0 < s <= 1.0 for s in stages):
        raise PhysemeError(
            f"the fit's stages must lie in (0, 1] and end at 1.0 (the target), not {stages}"
        )


def _solve(
    worker: ModelWorker,
    model: ModelBundle,
    markers_mm: FloatArray,
    settings: dict[str, Any],
    neutral_mm: FloatArray | None = None,
    stages: tuple[float, ...] = (1.0,),
    reply_timeout_s: float = 600.0,
) -> tuple[FrameRow, pb.SimulationState | None]:
    """The inverse solve of ``markers_mm`` through the ``stages`` (fractions of the
    way from ``neutral_mm``): the row of the last frame and the worker's state there
    (the equilibrium it found, None if the worker sent none). ``reply_timeout_s``: the
    longest wait for one stage's solve."""
    _check_stages(stages)
    base = markers_mm if neutral_mm is None else neutral_mm
    frames = np.stack([base + s * (markers_mm - base) for s in stages])
    task = ShardTask(
        job_id=0,
        shard_id=0,
        take_id=0,
        attempt=1,
        holder="fit-shape",
        model_path=str(model.path),
        first_frame=0,
        commit_start=len(stages) - 1,
        end=len(stages),
        markers_m=frames * 1e-3,
        settings=settings,
        reply_timeout_s=reply_timeout_s,
        include_states=True,
    )
    rows: list[FrameRow] = []
    end: ShardEnd | None = None
    for event in iter_shard(worker, task, lambda: False):
        if isinstance(event, ShardEnd):
            end = event
            break
        rows.append(event)
    if end is None or end.kind is not EndKind.COMPLETED or not rows:
        raise PhysemeError(
            f"the inverse solve failed: {end.message if end is not None else 'no result'}"
        )
    return rows[-1], end.last_frame_state


#: Frames of the forward ramp from the rest state to the fit when the fit has contact
#: (or when one load step from rest does not converge): each frame is warm-started
#: from the one before, so the lips reach the fitted state pressed against each other
#: and the teeth instead of jumping through them.
CONTACT_RAMP_FRAMES = 8

#: Newton iterations at most per load step of the final forward solve (and of each of
#: ``physeme model response``'s; the worker's default is 50): where fibres relax below
#: their tone they push, and projected Newton converges only linearly there. A pucker
#: fitted by fascicle took 338 iterations from the rest state in one step (65 s at 27k
#: tets).
FORWARD_MAX_NEWTON_ITERATIONS = 500


def _forward(
    worker: ModelWorker,
    activations: FloatArray,
    jaw: FloatArray,
    timeout_s: float = 600.0,
    contact: dict[str, Any] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """(markers M × 3, nodes N × 3) in mm at the equilibrium of (activations, jaw)
    reached from the rest state, with ``contact`` (``ContactSettings`` fields) in it
    when given."""
    if not contact:
        try:
            return _forward_ramp(worker, activations, jaw, 1, timeout_s, None)
        except _ForwardFailedError:
            pass  # From rest in one load step: retry along the ramp below.
    return _forward_ramp(worker, activations, jaw, CONTACT_RAMP_FRAMES, timeout_s, contact)


class _ForwardFailedError(PhysemeError):
    """The forward solve of the ramp's last frame did not converge."""


def _forward_ramp(
    worker: ModelWorker,
    activations: FloatArray,
    jaw: FloatArray,
    steps: int,
    timeout_s: float,
    contact: dict[str, Any] | None,
    warm_start: pb.SimulationState | None = None,
) -> tuple[FloatArray, FloatArray]:
    """:func:`_forward` along ``steps`` equal steps from the rest state, each frame
    warm-started from the one before; with ``warm_start`` (``steps`` 1), the
    equilibrium Newton reaches from that state instead: from the inverse's final
    state, the equilibrium the inverse found, to the forward solve's tolerance."""
    ramp = np.arange(1, steps + 1)[:, None] / steps
    request = build_forward_request(activations * ramp, jaw * ramp, include_nodes=True)
    request.newton.max_iterations = FORWARD_MAX_NEWTON_ITERATIONS
    if warm_start is not None:
        request.warm_start.CopyFrom(warm_start)
    if contact:
        request.contact.CopyFrom(pb.ContactSettings(**contact))
    result = run_forward(worker.process, request, timeout_per_frame_s=timeout_s)
    if result.failed_frames:
        raise _ForwardFailedError("the forward solve at the fitted activations did not converge")
    if result.nodes_m is None or not len(result.markers_m):
        raise PhysemeError("the worker sent no forward frame")
    return result.markers_m[-1] * 1e3, result.nodes_m[-1] * 1e3


def fit_shape(
    bundle: Path,
    target: Path,
    png: Path | None = None,
    settings: dict[str, Any] | None = None,
    worker_settings: WorkerSettings | None = None,
    stages: tuple[float, ...] = DEFAULT_STAGES,
    reply_timeout_s: float = 600.0,
    added: Sequence[Path] = (),
    weight: float = 1.0,
) -> ShapeFit:
    """Fits the ICT-topology mesh ``target`` with the model ``bundle`` (see the module).

    Args:
        added: Shapes whose displacements from the neutral are added to the target's
            (:func:`combined_target_mm`; e.g. mouthClose over jawOpen).
        weight: The combination's weight, its displacement from the neutral scaled by
            it (:func:`combined_target_mm`).
        png: Where to write the picture (None: no picture).
        settings: InverseSettings fields over :data:`DEFAULT_SETTINGS`.
        stages: The continuation (:data:`DEFAULT_STAGES`), e.g. ``(0.5, 1.0, 1.0)``;
            ``(1.0,)`` solves the target straight from the rest state.
        reply_timeout_s: The longest wait for one stage's inverse solve (and the
            final forward solve), seconds. With contact in the settings a stage
            takes 10-20x as long as without (7-20 min at ~18k tets measured).

    Raises:
        PhysemeError: unreadable model or target, not an ICT model, a failed solve.
    """
    fits = fit_shapes(
        bundle, [target], lambda _: png, settings, worker_settings, stages, reply_timeout_s,
        added, weight,
    )  # fmt: skip
    with closing(fits):
        result = next(fits)
    if isinstance(result, FailedFit):
        raise result.error
    return result


@dataclass(frozen=True)
class FailedFit:
    """A target :func:`fit_shapes` could not fit, and why."""

    target: Path
    error: PhysemeError
    seconds: float

    def summary(self) -> dict[str, Any]:
        """The failure, JSON-ready."""
        return {"target": str(self.target), "error": str(self.error), "seconds": self.seconds}


def fit_shapes(
    bundle: Path,
    targets: Sequence[Path],
    png_for: Callable[[Path], Path | None] = lambda _: None,
    settings: dict[str, Any] | None = None,
    worker_settings: WorkerSettings | None = None,
    stages: tuple[float, ...] = DEFAULT_STAGES,
    reply_timeout_s: float = 600.0,
    added: Sequence[Path] = (),
    weight: float = 1.0,
) -> Generator[ShapeFit | FailedFit, None, None]:
    """Fits each of ``targets`` in turn as :func:`fit_shape` does (the same ``added``
    shapes and ``weight`` for every one; ``png_for(target)``: its picture's path),
    with one worker that loads the model once, and yields each result as it is done.

    A target that cannot be fitted (unreadable, not ICT topology, a solve that fails
    or a worker that dies: the next target gets a fresh one) is yielded as a
    :class:`FailedFit` with the error, and the next one goes on: one bad shape does
    not lose the others' fits.

    Raises:
        PhysemeError: the model is unreadable, or the stages are invalid (nothing can
            be fitted).
    """
    _check_stages(stages)
    model = read_bundle(bundle)
    worker = ModelWorker(worker_settings)
    try:
        for target in targets:
            started = time.perf_counter()
            try:
                read = _read_target(model, target, added, weight)
            except PhysemeError as error:
                yield FailedFit(target, error, time.perf_counter() - started)
                continue
            try:
                yield _fit_loaded(
                    worker,
                    model,
                    read,
                    png_for(target),
                    settings,
                    stages,
                    reply_timeout_s,
                )
            except PhysemeError as error:
                worker.close()  # A fresh worker for the next target, whatever this left.
                worker = ModelWorker(worker_settings)
                yield FailedFit(target, error, time.perf_counter() - started)
    finally:
        worker.close()


@dataclass(frozen=True)
class _Target:
    """A target read off its mesh (mm): the combination and its markers."""

    path: Path
    added: tuple[Path, ...]
    weight: float
    vertices_mm: FloatArray
    markers_mm: FloatArray


def _read_target(model: ModelBundle, target: Path, added: Sequence[Path], weight: float) -> _Target:
    """``target`` with ``added`` at ``weight`` (:func:`combined_target_mm`), and the
    model's markers' targets on it (:func:`target_markers_mm`)."""
    vertices = combined_target_mm(target, added, weight)
    markers = target_markers_mm(model, vertices, target)
    return _Target(target, tuple(added), weight, vertices, markers)


def _fit_loaded(
    worker: ModelWorker,
    model: ModelBundle,
    target: _Target,
    png: Path | None,
    settings: dict[str, Any] | None,
    stages: tuple[float, ...],
    reply_timeout_s: float,
) -> ShapeFit:
    """:func:`fit_shape` of a target read, with ``worker`` (the model loaded if it is
    not yet)."""
    started = time.perf_counter()
    target_mm = target.markers_mm
    neutral_mm = model.marker_positions_m() * 1e3
    options = {**DEFAULT_SETTINGS, **(settings or {})}
    worker.ensure_model(str(model.path))
    row, state = _solve(worker, model, target_mm, options, neutral_mm, stages, reply_timeout_s)
    activations = np.asarray(row.activations, dtype=np.float64)
    jaw = np.asarray(row.jaw, dtype=np.float64)
    contact = options.get("contact")
    rest_mm, rest_nodes_mm = _forward(worker, activations, jaw, reply_timeout_s, contact)
    if state is not None and state.positions:
        fit_mm, nodes_mm = _forward_ramp(
            worker, activations, jaw, 1, reply_timeout_s, contact, warm_start=state
        )
    else:
        fit_mm, nodes_mm = rest_mm, rest_nodes_mm
    error = np.linalg.norm(fit_mm - target_mm, axis=1)
    rms = _rms_mm(fit_mm, target_mm)
    displacement_rms = _rms_mm(target_mm, neutral_mm)
    result = ShapeFit(
        target=target.path,
        model=model.path,
        rms_mm=rms,
        max_error_mm=float(error.max()),
        displacement_rms_mm=displacement_rms,
        explained=_explained(rms, displacement_rms),
        activations={
            name: float(a) for name, a in zip(model.muscle_names, activations, strict=True)
        },
        jaw_opening_deg=math.degrees(float(jaw[0])),
        jaw_slide_mm=(float(jaw[1]) * 1e3, float(jaw[2]) * 1e3),
        status=str(row.status),
        lm_iterations=row.lm_iterations,
        inverse_rms_mm=row.marker_rms_mm,
        from_rest_rms_mm=_rms_mm(rest_mm, target_mm),
        seconds=time.perf_counter() - started,
        target_markers_mm=target_mm,
        fit_markers_mm=fit_mm,
        neutral_markers_mm=neutral_mm,
        fit_nodes_mm=nodes_mm,
        target_vertices_mm=target.vertices_mm,
        added=target.added,
        weight=target.weight,
        marker_names=tuple(model.marker_names),
    )
    if png is not None:
        render_fit(png, model, result)
        result = ShapeFit(**{**result.__dict__, "png": png})
    return result


def largest_changes(activations: dict[str, float]) -> list[tuple[str, float]]:
    """(muscle, activation) by |activation|, largest first: the changes from the
    neutral, a muscle relaxed below its resting tone's negative."""
    return sorted(activations.items(), key=lambda kv: -abs(kv[1]))


def render_fit(path: Path, model: ModelBundle, fit: ShapeFit) -> Path:
    """Three front views: the target (its face and markers), the fit (the model's skin at
    the solution, markers), and the per-marker error (colour) with the target's
    displacement (arrows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from physeme.model.render import draw_skin

    fig, axes = plt.subplots(1, 3, figsize=(18, 7.5), dpi=100)
    _, polygons = read_obj(fit.target)
    target_mesh = fit.target_vertices_mm
    face = [p for p in polygons if all(v < 9409 for v in p)]
    triangles = np.array(
        [(p[0], p[k], p[k + 1]) for p in face for k in range(1, len(p) - 1)], dtype=np.int64
    )
    lo = fit.neutral_markers_mm.min(axis=0) - 15.0
    hi = fit.neutral_markers_mm.max(axis=0) + 15.0
    draw_skin(axes[0], target_mesh, triangles)
    axes[0].scatter(*fit.target_markers_mm[:, :2].T, s=5, c="k", zorder=5)
    combination = " + ".join(p.name for p in (fit.target, *fit.added))
    if fit.weight != 1.0:
        combination = f"{fit.weight:g} × ({combination})"
    axes[0].set_title("target: " + combination)
    draw_skin(axes[1], fit.fit_nodes_mm, model.skin_triangles)
    axes[1].scatter(*fit.fit_markers_mm[:, :2].T, s=5, c="tab:blue", zorder=5, label="fit")
    axes[1].scatter(
        *fit.target_markers_mm[:, :2].T, s=5, c="k", marker="x", zorder=5, label="target"
    )
    axes[1].legend(loc="lower right", fontsize=8)
    axes[1].set_title(
        f"fit: jaw {fit.jaw_opening_deg:.1f}°, "
        + ", ".join(f"{k} {v:+.2f}" for k, v in largest_changes(fit.activations)[:3]),
        fontsize=9,
    )
    error = np.linalg.norm(fit.fit_markers_mm - fit.target_markers_mm, axis=1)
    draw_skin(axes[2], model.nodes_m * 1e3, model.skin_triangles, alpha=0.35)
    d = fit.target_markers_mm - fit.neutral_markers_mm
    axes[2].quiver(
        fit.neutral_markers_mm[:, 0], fit.neutral_markers_mm[:, 1], d[:, 0], d[:, 1],
        angles="xy", scale_units="xy", scale=1.0, width=0.002, color="0.4",
    )  # fmt: skip
    points = axes[2].scatter(
        *fit.neutral_markers_mm[:, :2].T, s=14, c=error, cmap="magma_r", zorder=5,
        vmin=0.0, vmax=max(float(error.max()), 1e-6),
    )  # fmt: skip
    fig.colorbar(points, ax=axes[2], label="marker error (mm)", shrink=0.7)
    axes[2].set_title(
        f"error: RMS {fit.rms_mm:.2f} mm of {fit.displacement_rms_mm:.2f} mm moved, "
        f"explained {fit.explained:.2f}",
        fontsize=9,
    )
    for ax in axes:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("mm")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
