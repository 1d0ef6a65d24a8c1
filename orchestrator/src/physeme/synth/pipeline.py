"""Synthesis end to end: a phone timeline + a physeme library + a model → animated speech.

:func:`synthesize` runs the steps of the reference's §5 in order, each one reported to
``progress``:

1. **basis**: the model's quasistatic response per control (cached per model hash), for
   the selection weights ``d`` and the preview (:mod:`physeme.synth.basis`);
2. **select**: one physeme per phone by annealing the overlap cost (seeded);
3. **arrange**: time-scale, clamp leads, blend with C¹ weights; head velocities
   integrated into poses; an expression added (optional);
4. **preview**: the blended signal through the linear basis — no simulation;
5. **simulate**: the forward simulation of the blended signal (unless disabled);
6. **write**: OBJ sequence, USD, EXR displacement maps, activation plot, contact sheet,
   ``signal.npz`` and ``report.json`` (see :mod:`physeme.synth.outputs`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from physeme.align.phones import Phone, PhoneTimeline
from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle
from physeme.physemes.physeme import Physeme
from physeme.synth.arrange import ArrangeOptions, BlendedSignal, arrange
from physeme.synth.basis import ShapeBasis, basis_for
from physeme.synth.expression import add_expression
from physeme.synth.head import head_poses
from physeme.synth.outputs import (
    PlotSlot,
    contact_sheet,
    plot_activations,
    uv_layout,
    write_displacement_maps,
    write_obj_sequence,
    write_usd,
)
from physeme.synth.select import AnnealOptions, Selection, select_physemes
from physeme.v1 import worker_pb2 as pb
from physeme.worker.process import WorkerProcess
from physeme.worker.simulate import SimulatedSequence, SkinMesh, simulate

FloatArray = npt.NDArray[np.float64]

#: Progress callback: (stage name, done, total).
Progress = Callable[[str, int, int], None]


@dataclasses.dataclass(frozen=True)
class SynthOptions:
    """How a synthesis runs and what it writes.

    Attributes:
        rate_hz: Output frames per second; None = the physemes' own rate.
        seed: Seed of the annealing (same inputs and seed → same arrangement).
        max_candidates: Candidates per phone at most (best quality first).
        anneal_sweeps: Annealing moves per alternative candidate.
        expression: (muscles,) activations added to the speech (clamped), or None.
        expression_gain: Scale of the expression.
        simulate: Run the forward simulation (False: the preview only).
        exr_size: Texels per side of the displacement maps (0: no maps).
        write_obj: Write the OBJ sequence.
        write_usd: Write ``sequence.usda``.
        contact_frames: Frames on the contact sheet at most (0: none).
        forward_request: Builds the Forward request from (activations, jaw, rate_hz);
            None = the plain quasistatic one without contact (dynamics, contact and
            objects go here, see :func:`physeme.worker.forward.build_forward_request`).
        basis_cache: Where the model's basis is kept (default: beside the outputs).
    """

    rate_hz: float | None = None
    seed: int = 0
    max_candidates: int = 30
    anneal_sweeps: int = 100
    expression: FloatArray | None = None
    expression_gain: float = 1.0
    simulate: bool = True
    exr_size: int = 256
    write_obj: bool = True
    write_usd: bool = True
    contact_frames: int = 12
    forward_request: Callable[[FloatArray, FloatArray, float], pb.Forward] | None = None
    basis_cache: Path | None = None


@dataclasses.dataclass(frozen=True)
class SynthResult:
    """Everything a synthesis made (arrays in the head's frame unless said otherwise).

    Attributes:
        timeline: The target phones.
        choices: The physeme of each slot (None for pauses).
        selection: The annealing's choice indices and cost.
        blended: The blended signal (activations before the expression).
        activations: (F, muscles) what was simulated (expression included).
        jaw: (F, 3) rad, m, m.
        head_poses: (F, 4, 4) head → world, metres.
        preview_markers_mm, preview_skin_mm: The linear preview.
        skin: The skin mesh of the ``*_skin_mm`` arrays.
        simulated: The forward simulation, or None.
        report: The JSON report (also written as ``report.json``).
        out: The output folder.
    """

    timeline: PhoneTimeline
    choices: tuple[Physeme | None, ...]
    selection: Selection
    blended: BlendedSignal
    activations: FloatArray
    jaw: FloatArray
    head_poses: FloatArray
    preview_markers_mm: FloatArray
    preview_skin_mm: FloatArray
    skin: SkinMesh
    simulated: SimulatedSequence | None
    report: dict[str, Any]
    out: Path

    @property
    def times_s(self) -> FloatArray:
        """(F,) sample times, seconds on the timeline."""
        return self.blended.times_s.numpy()

    @property
    def markers_mm(self) -> FloatArray:
        """(F, M, 3) the simulated markers if simulated, else the preview's."""
        return self.preview_markers_mm if self.simulated is None else self.simulated.markers_mm

    @property
    def skin_mm(self) -> FloatArray:
        """(F, V, 3) the simulated skin if simulated, else the preview's."""
        return self.preview_skin_mm if self.simulated is None else self.simulated.skin_mm


def library_rate(library: Mapping[Phone, Sequence[Physeme]]) -> float:
    """The physemes' sample rate (the most common one)."""
    rates = [p.rate_hz for group in library.values() for p in group]
    if not rates:
        raise PhysemeError("the physeme library is empty")
    values, counts = np.unique(np.round(rates, 6), return_counts=True)
    return float(values[np.argmax(counts)])


def missing_phones(
    timeline: PhoneTimeline, library: Mapping[Phone, Sequence[Physeme]]
) -> list[str]:
    """Phones of the timeline (pauses aside) the library has no physeme for."""
    return sorted(
        {
            i.phone.value
            for i in timeline.intervals
            if not i.phone.is_pause and not library.get(i.phone)
        }
    )


def to_world(points_mm: FloatArray, poses: FloatArray) -> FloatArray:
    """(F, P, 3) head-frame points → world, with (F, 4, 4) head → world poses in metres."""
    world: FloatArray = np.einsum("fij,fpj->fpi", poses[:, :3, :3], points_mm)
    return world + poses[:, None, :3, 3] * 1e3


def synthesize(
    timeline: PhoneTimeline,
    library: Mapping[Phone, Sequence[Physeme]],
    model: ModelBundle,
    worker: WorkerProcess,
    out: Path,
    options: SynthOptions | None = None,
    progress: Progress | None = None,
    context: Mapping[str, Any] | None = None,
) -> SynthResult:
    """Synthesizes ``timeline`` from ``library`` on ``model`` and writes the outputs to ``out``.

    Args:
        worker: A worker; the model is loaded into it here.
        context: Extra facts for the report (text, audio, physeme set, ...).

    Raises:
        PhysemeError: A phone has no physeme, the physemes do not fit the model, or
            the worker failed.
    """
    options = options or SynthOptions()
    report_progress: Progress = progress or (lambda stage, done, total: None)
    missing = missing_phones(timeline, library)
    if missing:
        raise PhysemeError(
            f"the physeme library has no physeme for {', '.join(missing)}; "
            "capture and invert takes with these phones, then rebuild the store"
        )
    muscles = len(model.muscle_names)
    library_muscles = {p.muscle_count for group in library.values() for p in group}
    if library_muscles != {muscles}:
        raise PhysemeError(
            f"the physemes have {sorted(library_muscles)} muscles; the model has {muscles}"
        )
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}

    def timed(name: str) -> Callable[[], None]:
        started = time.perf_counter()
        return lambda: seconds.__setitem__(name, round(time.perf_counter() - started, 3))

    done = timed("load_model")
    worker.request(pb.LoadModel(path=str(model.path)))
    done()
    report_progress("basis", 0, 1)
    done = timed("basis")
    basis: ShapeBasis = basis_for(
        worker, model, options.basis_cache or out / f"basis-{model.sha256[:16]}.npz"
    )
    done()
    report_progress("basis", 1, 1)

    rate = options.rate_hz or library_rate(library)
    arrange_options = ArrangeOptions(rate_hz=rate)
    report_progress("select", 0, 1)
    done = timed("select")
    choices, selection = select_physemes(
        timeline,
        library,
        channel_weights=torch.as_tensor(basis.selection_weights()),
        max_candidates=options.max_candidates,
        anneal_options=AnnealOptions(seed=options.seed, sweeps=options.anneal_sweeps),
        arrange_options=arrange_options,
    )
    done()
    report_progress("select", 1, 1)
    done = timed("arrange")
    blended = arrange(timeline, choices, arrange_options, muscle_count=muscles)
    activations_t = blended.activations.to(torch.float64)
    if options.expression is not None:
        activations_t = add_expression(
            activations_t,
            torch.as_tensor(options.expression),
            options.expression_gain,
            lower=torch.as_tensor(model.activation_lower),
            upper=torch.as_tensor(model.activation_upper),
        )
    activations = activations_t.numpy()
    jaw = blended.jaw.to(torch.float64).numpy()
    poses = head_poses(blended).numpy()
    done()
    done = timed("preview")
    preview_skin, preview_markers = basis.preview(activations, jaw)
    done()

    simulated: SimulatedSequence | None = None
    if options.simulate:
        frames = len(activations)
        report_progress("simulate", 0, frames)
        done = timed("simulate")
        request = (
            options.forward_request(activations, jaw, rate) if options.forward_request else None
        )
        simulated = simulate(
            worker,
            model,
            activations,
            jaw,
            on_frame=lambda f: report_progress("simulate", f + 1, frames),
            request=request,
        )
        done()

    result_skin = preview_skin if simulated is None else simulated.skin_mm
    result_markers = preview_markers if simulated is None else simulated.markers_mm
    done = timed("write")
    paths = _write_outputs(
        out,
        options,
        basis,
        blended,
        timeline,
        activations,
        jaw,
        poses,
        result_skin,
        model.muscle_names,
        report_progress,
    )
    np.savez_compressed(
        out / "signal.npz",
        times_s=blended.times_s.numpy(),
        activations=activations,
        jaw=jaw,
        head_poses=poses,
        markers_mm=result_markers,
        preview_markers_mm=preview_markers,
        muscle_names=np.array(model.muscle_names),
        rate_hz=rate,
    )
    paths["signal"] = str(out / "signal.npz")
    done()
    report = _report(
        timeline,
        choices,
        selection,
        blended,
        model,
        simulated,
        preview_markers,
        paths,
        seconds,
        options,
        context or {},
    )
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return SynthResult(
        timeline=timeline,
        choices=tuple(choices),
        selection=selection,
        blended=blended,
        activations=activations,
        jaw=jaw,
        head_poses=poses,
        preview_markers_mm=preview_markers,
        preview_skin_mm=preview_skin,
        skin=basis.skin,
        simulated=simulated,
        report=report,
        out=out,
    )


def _slot_caption(timeline: PhoneTimeline, times_s: FloatArray) -> list[tuple[int, str]]:
    picks = []
    for interval in timeline.intervals:
        middle = (interval.start_s + interval.end_s) / 2
        frame = int(np.argmin(np.abs(times_s - middle)))  # the frame nearest mid-slot
        picks.append((frame, f"{interval.phone.value}  {times_s[frame]:.2f} s"))
    return picks


def _write_outputs(
    out: Path,
    options: SynthOptions,
    basis: ShapeBasis,
    blended: BlendedSignal,
    timeline: PhoneTimeline,
    activations: FloatArray,
    jaw: FloatArray,
    poses: FloatArray,
    skin_mm: FloatArray,
    muscle_names: Sequence[str],
    progress: Progress,
) -> dict[str, Any]:
    skin = basis.skin
    times = blended.times_s.numpy()
    uv, texels = uv_layout(skin, max(options.exr_size, 16))
    world = to_world(skin_mm, poses)
    paths: dict[str, Any] = {}
    steps = 2 + int(options.write_obj) + int(options.write_usd) + int(options.exr_size > 0)
    step = 0

    def advance() -> None:
        nonlocal step
        step += 1
        progress("write", step, steps)

    if options.write_obj:
        objs = write_obj_sequence(out / "obj", skin, world, uv)
        paths["obj"] = {"folder": str(out / "obj"), "frames": len(objs)}
        advance()
    if options.write_usd:
        paths["usd"] = str(write_usd(out / "sequence.usda", skin, world, blended.rate_hz, uv))
        advance()
    if options.exr_size > 0:
        maps = write_displacement_maps(out / "exr", texels, skin_mm, skin.rest_mm)
        paths["exr"] = {"folder": str(out / "exr"), "frames": len(maps), "size": texels.size}
        advance()
    slots = [
        PlotSlot(
            label=p.phone.value,
            start_s=p.start_s,
            end_s=p.end_s,
            source="pause" if p.physeme is None else p.physeme.take,
        )
        for p in blended.placements
    ]
    paths["activation_plot"] = str(
        plot_activations(
            out / "activations.png",
            times,
            activations,
            muscle_names,
            np.degrees(jaw[:, 0]),
            slots,
            blended.weights().numpy(),
            title="synthesized: " + " ".join(i.phone.value for i in timeline.intervals),
        )
    )
    advance()
    if options.contact_frames > 0:
        picks = _slot_caption(timeline, times)
        if len(picks) > options.contact_frames:
            keep = np.linspace(0, len(picks) - 1, options.contact_frames).round().astype(int)
            picks = [picks[k] for k in keep]
        mouth_top = float(np.median(skin.rest_mm[:, 1])) + 25.0
        paths["contact_sheet"] = str(
            contact_sheet(
                out / "contact_sheet.png",
                skin,
                skin_mm,
                picks,
                title="synthesized frames (phone at mid-slot)",
                crop_below_mm=mouth_top,
            )
        )
    advance()
    return paths


def _report(
    timeline: PhoneTimeline,
    choices: Sequence[Physeme | None],
    selection: Selection,
    blended: BlendedSignal,
    model: ModelBundle,
    simulated: SimulatedSequence | None,
    preview_markers: FloatArray,
    paths: dict[str, Any],
    seconds: dict[str, float],
    options: SynthOptions,
    context: Mapping[str, Any],
) -> dict[str, Any]:
    frames = len(blended.times_s)
    report: dict[str, Any] = {
        **context,
        "model": {"path": str(model.path), "sha256": model.sha256},
        "rate_hz": blended.rate_hz,
        "frames": frames,
        "duration_s": round(timeline.duration_s, 4),
        "seed": options.seed,
        "selection_cost": selection.cost,
        "slots": [
            {
                "phone": p.phone.value,
                "start_s": round(p.start_s, 4),
                "end_s": round(p.end_s, 4),
                "scale": round(p.scale, 4),
                "take": None if c is None else c.take,
                "source_start_s": None if c is None else round(c.t0_s, 4),
                "quality": None if c is None else round(c.quality, 4),
            }
            for p, c in zip(blended.placements, choices, strict=True)
        ],
        "seconds": seconds,
        "outputs": paths,
    }
    if simulated is not None:
        difference = np.linalg.norm(preview_markers - simulated.markers_mm, axis=2)
        report["simulation"] = {
            "converged_frames": int(simulated.converged.sum()),
            "frames": simulated.frame_count,
            "seconds_per_frame": round(simulated.seconds / max(1, simulated.frame_count), 4),
            "newton_iterations_mean": round(float(simulated.newton_iterations.mean()), 2),
            "preview_vs_simulation_marker_rms_mm": round(float(np.sqrt(np.mean(difference**2))), 4),
        }
    return report
