"""Benchmark of dynamic against quasistatic forward simulation on fast synthesized speech.

What it measures, on one face model (a built bundle, or the generated face
built on the fly):

* a fast sentence from the project's speech generator (:func:`speech_sentence`:
  espeak-ng speaks it at a fast rate, so that its phones last ~60 ms; its
  phone events become a timeline; Cohen–Massaro coarticulation of the phone
  targets gives the muscle activations and jaw, at the benchmark's frame
  rate), simulated quasistatically, with backward Euler and with Newmark;
* per mode: RMS and peak jerk (third time derivative) and peak acceleration
  of the marker paths (finite differences at the frame rate), seconds per
  frame, factorizations per frame, the cost per frame as a multiple of one
  Cholesky factorization (seconds per frame / mean seconds of one
  factorization of that run) and the frames whose solve converged;
* the same for the input itself (:func:`input_statistics`: the jerk of the
  activation and jaw signals), so the quasistatic jerk can be read as the
  input's: a quasistatic face follows every kink of its input at once;
* an object scene: a lollipop (an 8 mm candy ball, :func:`lollipop`) held at
  the lips (:func:`lips_centre`: on the midline where the lips meet, pressed
  ``press_mm`` into them) while the face says the sentence, backward Euler with
  contact on, and the same without the object: convergence, cost, deepest
  penetration, and front/side PNG frames of both.

Damping: the dynamic modes run with Rayleigh damping D = αM + βK at
``--rayleigh-mass`` / ``--rayleigh-stiffness`` (defaults α = 10 /s, β = 0.002 s,
the worker's own, see :data:`BENCH_RAYLEIGH`). A mode of angular frequency ω
has the damping ratio ζ(ω) = α/(2ω) + βω/2: its minimum √(αβ) = 0.14 is at
ω = √(α/β) ≈ 71 rad/s (11 Hz), so modes near there ring for a few periods. ArtiSynth's face
model (``BadinJawTongueFaceTension``) uses α 80, β 0.02 (every mode at least
critically damped); measured on this sentence it is worse, not smoother: the
heavy stiffness damping makes each step's Newton hard (about 100 factorizations
per frame with backward Euler, 8 of 71 frames failed) and the path jumps where a
step fails (RMS jerk 1705 m/s³ against 204 at the defaults).

:func:`main` is a typer command (``physeme bench dynamics``): it prints a
table and writes the numbers as JSON.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
import typer

from physeme.capture.generated import jaw_to_worker
from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.v1 import worker_pb2 as pb
from physeme.worker.forward import (
    Contact,
    Dynamics,
    ForwardMode,
    ForwardResult,
    RigidObject,
    build_forward_request,
    pose,
    run_forward,
)
from physeme.worker.process import WorkerProcess

FloatArray = npt.NDArray[np.float64]

BENCH_RAYLEIGH: tuple[float, float] = (10.0, 0.002)
"""(α 1/s, β s) of the benchmark's Rayleigh damping: the worker's defaults."""

DEFAULT_TEXT = "Bob may wash the blue sheep"
"""The benchmark's sentence: bilabial closures, rounding, spreading and jaw opening."""

DEFAULT_RATE_WPM = 250
"""espeak-ng's rate for the sentence, words per minute: the phones of :data:`DEFAULT_TEXT`
then last 63 ms on average (median 58 ms; at espeak's usual 140 wpm about twice that)."""

LEAD_S = 0.1
"""Silence before and after the sentence, seconds (the face starts and ends at rest)."""


def speech_sentence(
    muscle_names: list[str],
    text: str = DEFAULT_TEXT,
    rate_wpm: int = DEFAULT_RATE_WPM,
    rate_hz: float = 100.0,
) -> tuple[FloatArray, FloatArray, dict[str, Any]]:
    """Activations (F × #muscles), jaw (F × 3: rad, m, m) and facts of a synthesized sentence.

    espeak-ng speaks ``text`` at ``rate_wpm``; its phoneme events (with
    :data:`LEAD_S` of silence either side) are the phone timeline; the
    nominal Cohen–Massaro coarticulation (no repetition variation) of the
    phone targets is sampled at ``rate_hz``. The columns follow
    ``muscle_names`` (the generated face's muscles, in any order).

    Raises:
        PhysemeError: a model muscle has no articulatory target.
    """
    from physeme.capture.speech.coarticulation import coarticulate, frame_times
    from physeme.capture.speech.espeak import synthesize
    from physeme.capture.speech.phonemes import timeline_from_events

    synthesis = synthesize(text, rate_wpm=rate_wpm)
    lead = round(LEAD_S * synthesis.rate_hz)
    timeline = timeline_from_events(
        synthesis.events,
        len(synthesis.samples),
        synthesis.rate_hz,
        lead_samples=lead,
        tail_samples=lead,
    )
    signals = coarticulate(timeline, frame_times(timeline.end_s, rate_hz))
    column = {name: i for i, name in enumerate(signals.muscle_names)}
    missing = [name for name in muscle_names if name not in column]
    if missing:
        raise PhysemeError(
            f"the model's muscles {', '.join(missing[:5])} have no speech targets "
            "(the benchmark's signal is for the generated face's muscles)"
        )
    activations = signals.activations[:, [column[name] for name in muscle_names]]
    phones = [i.end_s - i.start_s for i in timeline.intervals if not i.phone.is_pause]
    facts = {
        "text": text,
        "rate_wpm": rate_wpm,
        "phones": [i.phone.value for i in timeline.intervals],
        "phone_ms_mean": 1e3 * float(np.mean(phones)),
        "phone_ms_median": 1e3 * float(np.median(phones)),
        "duration_s": timeline.end_s,
    }
    return np.clip(activations, 0.0, 1.0), jaw_to_worker(signals.jaw), facts


def input_statistics(activations: FloatArray, jaw: FloatArray, rate_hz: float) -> dict[str, float]:
    """RMS and peak of the input's third derivative: activations (1/s³) and jaw opening (rad/s³)."""
    dt = 1.0 / rate_hz
    a = np.diff(activations, n=3, axis=0) / dt**3
    j = np.diff(jaw[:, 0], n=3) / dt**3
    return {
        "activation_rms_jerk_per_s3": float(np.sqrt((a**2).mean())),
        "activation_peak_jerk_per_s3": float(np.abs(a).max()),
        "jaw_rms_jerk_rad_s3": float(np.sqrt((j**2).mean())),
        "jaw_peak_jerk_rad_s3": float(np.abs(j).max()),
    }


def motion_statistics(markers_m: FloatArray, rate_hz: float) -> dict[str, float]:
    """Peak acceleration and RMS / peak jerk of F × M × 3 marker paths (m/s², m/s³)."""
    dt = 1.0 / rate_hz
    acceleration = np.diff(markers_m, n=2, axis=0) / dt**2
    jerk = np.diff(markers_m, n=3, axis=0) / dt**3
    a = np.linalg.norm(acceleration, axis=2)
    j = np.linalg.norm(jerk, axis=2)
    return {
        "peak_acceleration_m_s2": float(a.max()),
        "rms_jerk_m_s3": float(np.sqrt((j**2).mean())),
        "peak_jerk_m_s3": float(j.max()),
    }


def cost_statistics(result: ForwardResult) -> dict[str, float]:
    """Seconds per frame and that cost in units of one factorization of the run."""
    factorizations = int(result.factorizations.sum())
    per_factor = float(result.factor_seconds.sum()) / max(factorizations, 1)
    per_frame = float(result.seconds.mean()) if len(result.seconds) else 0.0
    return {
        "seconds_per_frame": per_frame,
        "factorizations_per_frame": factorizations / max(len(result.seconds), 1),
        "seconds_per_factorization": per_factor,
        "cost_in_factorizations": per_frame / per_factor if per_factor > 0 else float("nan"),
        "failed_frames": result.failed_frames,
        "converged_frames": sum(status == "converged" for status in result.status),
        "frames": len(result.status),
    }


def _midpoint(verts: list[FloatArray], cache: dict[tuple[int, int], int], a: int, b: int) -> int:
    """Index of the unit-sphere midpoint of edge (a, b), added once."""
    key = (min(a, b), max(a, b))
    if key not in cache:
        m = verts[a] + verts[b]
        verts.append(m / np.linalg.norm(m))
        cache[key] = len(verts) - 1
    return cache[key]


def lollipop(
    radius_m: float = 0.008, stick_m: float = 0.06, subdivisions: int = 2
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """A candy ball (icosphere) on a square stick along +z, in its own frame (metres)."""
    t = (1.0 + 5**0.5) / 2.0
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=np.float64,
    )
    f = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ]
    verts = [p / np.linalg.norm(p) for p in v]
    faces: list[tuple[int, int, int]] = [(x[0], x[1], x[2]) for x in f]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}
        new = []
        for a, b, c in faces:
            ab, bc, ca = (_midpoint(verts, cache, i, j) for i, j in ((a, b), (b, c), (c, a)))
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    ball = np.array(verts) * radius_m
    return ball, np.array(faces, dtype=np.int64)


def lips_centre(model: ModelBundle) -> FloatArray:
    """Where the lips meet on the midline, on the skin (metres).

    The skin nodes within 8 mm of the midline (x = 0; coarse faces have no
    node on it) and 15 mm of the mouth (|y|); the most forward one above
    y = 0 is the upper lip, below it the lower lip; the point returned is on
    the midline halfway between them in height, at the most forward skin
    depth found between them.
    """
    nodes = model.nodes_m[np.unique(model.skin_triangles)]
    near = nodes[(np.abs(nodes[:, 0]) < 0.008) & (np.abs(nodes[:, 1]) < 0.015)]
    upper, lower = near[near[:, 1] > 0], near[near[:, 1] <= 0]
    if len(upper) == 0 or len(lower) == 0:
        raise PhysemeError("no lips found near the midline (|x| < 8 mm, |y| < 15 mm)")
    top, bottom = upper[np.argmax(upper[:, 2])], lower[np.argmax(lower[:, 2])]
    between = near[(near[:, 1] > bottom[1]) & (near[:, 1] < top[1])]
    z = float(between[:, 2].max()) if len(between) else 0.5 * (top[2] + bottom[2])
    return np.array([0.0, 0.5 * (top[1] + bottom[1]), z])


def held_ball_centre(model: ModelBundle, radius_m: float, press_m: float) -> FloatArray:
    """Centre of a ball at :func:`lips_centre`, pressed ``press_m`` into the rest skin.

    On the line through the lips' meeting point along +z, the centre whose
    sphere holds the deepest rest skin node ``press_m`` inside (bisection).
    """
    skin = model.nodes_m[np.unique(model.skin_triangles)]
    centre = lips_centre(model)

    def depth(z: float) -> float:
        c = np.array([centre[0], centre[1], z])
        return float((radius_m - np.linalg.norm(skin - c, axis=1)).max())

    lo, hi = centre[2], centre[2] + radius_m + 0.01  # depth(lo) ≥ radius > press ≥ depth(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if depth(mid) > press_m else (lo, mid)
    return np.array([centre[0], centre[1], 0.5 * (lo + hi)])


def render_frame(
    path: Path,
    model: ModelBundle,
    result: ForwardResult,
    frame: int,
    obj: RigidObject | None,
    title: str,
) -> Path:
    """A front and side PNG of the skin at ``frame``, with the object if given."""
    import matplotlib.pyplot as plt

    from physeme.model.render import draw_skin

    row_of = np.full(len(model.nodes_m), -1)
    row_of[result.skin_nodes] = np.arange(len(result.skin_nodes))
    vertices = result.skin_m[frame] * 1e3
    faces = row_of[model.skin_triangles]
    colors = np.tile([0.93, 0.78, 0.68], (len(faces), 1))
    if obj is not None:
        p = obj.poses[min(frame, len(obj.poses) - 1)]
        ov = (obj.vertices_m @ p[:3, :3].T + p[:3, 3]) * 1e3
        faces = np.vstack([faces, obj.triangles + len(vertices)])
        vertices = np.vstack([vertices, ov])
        colors = np.vstack([colors, np.tile([0.85, 0.2, 0.35], (len(obj.triangles), 1))])
    fig, axes = plt.subplots(1, 2, figsize=(11, 6), dpi=100)
    for ax, view in zip(axes, ("front", "side"), strict=True):
        draw_skin(ax, vertices, faces, view, 1.0, colors)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(view)
    fig.suptitle(title)
    fig.savefig(path)
    plt.close(fig)
    return path


def build_generated_face(root: Path, tets: int, *, timeout_s: float = 900.0) -> Path:
    """Generates the face (seed 1) into ``root/spec`` and builds it at ~``tets`` tets.

    Returns the bundle directory ``root/bundle``; raises
    ``subprocess.CalledProcessError`` when physeme-model fails.
    """
    from physeme.model.generate import generate_face
    from physeme.settings import find_executable

    generate_face(root / "spec", target_tets=tets, seed=1)
    subprocess.run(
        [
            str(find_executable("physeme-model")),
            "build",
            str(root / "spec"),
            str(root / "bundle"),
            "--tets",
            str(tets),
        ],
        check=True,
        capture_output=True,
        timeout=timeout_s,
    )
    return root / "bundle"


def run_benchmark(
    bundle: Path,
    out: Path,
    *,
    text: str = DEFAULT_TEXT,
    rate_wpm: int = DEFAULT_RATE_WPM,
    rate_hz: float = 100.0,
    substeps: int = 2,
    rayleigh: tuple[float, float] = BENCH_RAYLEIGH,
    press_mm: float = 1.0,
    modes: tuple[ForwardMode, ...] = tuple(ForwardMode),
    object_scene: bool = True,
) -> dict[str, Any]:
    """Runs ``modes`` on the sentence and the object scene; writes PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    model = read_bundle(bundle)
    activations, jaw, facts = speech_sentence(
        model.muscle_names, text, rate_wpm=rate_wpm, rate_hz=rate_hz
    )
    # Every mode starts at the first frame's equilibrium, at rest (the
    # sentence's lead silence holds the neutral face, whose target is not the
    # unactivated rest shape): no start-up transient in the statistics.
    dynamics = Dynamics(
        substeps=substeps,
        rayleigh_mass_per_s=rayleigh[0],
        rayleigh_stiffness_s=rayleigh[1],
        start_at_first_frame_equilibrium=True,
    )
    report: dict[str, Any] = {
        "bundle": str(bundle),
        "frames": len(activations),
        "rate_hz": rate_hz,
        "sentence": facts,
        "substeps": substeps,
        "rayleigh_mass_per_s": rayleigh[0],
        "rayleigh_stiffness_s": rayleigh[1],
        "min_damping_ratio": float(np.sqrt(rayleigh[0] * rayleigh[1])),
        "input": input_statistics(activations, jaw, rate_hz),
        "modes": {},
    }
    with WorkerProcess() as worker:
        loaded = worker.request(pb.LoadModel(path=str(bundle))).model_loaded
        report["tets"] = loaded.tets
        report["nodes"] = loaded.nodes
        for mode in modes:
            request = build_forward_request(
                activations, jaw, mode=mode, frame_rate_hz=rate_hz, dynamics=dynamics
            )
            started = time.perf_counter()
            result = run_forward(worker, request, timeout_per_frame_s=600)
            entry = {**motion_statistics(result.markers_m, rate_hz), **cost_statistics(result)}
            entry["wall_seconds"] = time.perf_counter() - started
            report["modes"][mode.value] = entry
        if object_scene:
            report["object_scene"] = _object_scene(
                worker, model, out, activations, jaw, rate_hz, dynamics, press_mm * 1e-3
            )
    return report


def _object_scene(
    worker: WorkerProcess,
    model: ModelBundle,
    out: Path,
    activations: FloatArray,
    jaw: FloatArray,
    rate_hz: float,
    dynamics: Dynamics,
    press_m: float,
) -> dict[str, Any]:
    """The sentence with and without a lollipop held at the lips (backward Euler, contact)."""
    ball, triangles = lollipop()
    radius = float(np.linalg.norm(ball, axis=1).max())
    held = held_ball_centre(model, radius, press_m)
    frames = len(activations)
    # In from 1 mm off the lips over the lead silence, then held still.
    approach = max(1, round(LEAD_S * rate_hz))
    gap = np.clip(1.0 - np.arange(frames) / approach, 0.0, 1.0) * (press_m + 0.001)
    poses = np.stack([pose(held + np.array([0.0, 0.0, g])) for g in gap])
    candy = RigidObject(name="lollipop", vertices_m=ball, triangles=triangles, poses=poses)
    shown = int(np.argmax(jaw[:, 0]))  # The widest jaw opening.
    scene: dict[str, Any] = {
        "ball_centre_mm": (held * 1e3).round(2).tolist(),
        "ball_radius_mm": radius * 1e3,
        "press_mm": press_m * 1e3,
        "shown_frame": shown,
    }
    # From the rest shape: the quasistatic load steps to the first frame with
    # self contact and teeth on can stall, and the scene measures convergence
    # and penetration, not smoothness.
    from_rest = dynamics.model_copy(update={"start_at_first_frame_equilibrium": False})
    for label, objects in (("without_object", []), ("with_object", [candy])):
        request = build_forward_request(
            activations,
            jaw,
            mode=ForwardMode.BACKWARD_EULER,
            frame_rate_hz=rate_hz,
            dynamics=from_rest,
            contact=Contact(),
            objects=objects,
        )
        started = time.perf_counter()
        result = run_forward(worker, request, timeout_per_frame_s=600)
        png = render_frame(
            out / f"lollipop_{label}.png",
            model,
            result,
            shown,
            candy if objects else None,
            f"{label.replace('_', ' ')}, frame {shown} (widest jaw opening)",
        )
        moved = np.linalg.norm(result.skin_m[shown] - result.skin_m[0], axis=1).max()
        scene[label] = {
            "png": str(png),
            "max_penetration_mm": float(result.max_penetration_m.max() * 1e3),
            "max_skin_displacement_mm": float(moved * 1e3),
            "max_active_contacts": int(result.active_contacts.max()),
            "wall_seconds": time.perf_counter() - started,
            **cost_statistics(result),
        }
    return scene


def print_table(report: dict[str, Any]) -> None:
    """The benchmark's numbers as a plain-text table."""
    sentence = report["sentence"]
    print(
        f"'{sentence['text']}' at {sentence['rate_wpm']} wpm: phones {sentence['phone_ms_mean']:.0f} ms"
        f" (median {sentence['phone_ms_median']:.0f}), {report['frames']} frames at "
        f"{report['rate_hz']:g} Hz, {report['tets']} tets, {report['substeps']} substeps per frame, "
        f"Rayleigh α {report['rayleigh_mass_per_s']:g}/s β {report['rayleigh_stiffness_s']:g} s "
        f"(min damping ratio {report['min_damping_ratio']:.2f})"
    )
    header = (
        f"{'mode':<16}{'peak acc m/s²':>15}{'rms jerk m/s³':>15}{'peak jerk m/s³':>16}"
        f"{'fact/frame':>12}{'s/frame':>10}{'× factor':>10}{'converged':>11}"
    )
    print(header)
    rows = list(report["modes"].items()) + [
        (label, e) for label, e in report.get("object_scene", {}).items() if isinstance(e, dict)
    ]
    for mode, e in rows:
        motion = (
            f"{e['peak_acceleration_m_s2']:>15.3f}{e['rms_jerk_m_s3']:>15.1f}{e['peak_jerk_m_s3']:>16.1f}"
            if "rms_jerk_m_s3" in e
            else f"{'':>46}"
        )
        print(
            f"{mode:<16}{motion}{e['factorizations_per_frame']:>12.1f}{e['seconds_per_frame']:>10.3f}"
            f"{e['cost_in_factorizations']:>10.1f}{e['converged_frames']:>6}/{e['frames']:<4}"
        )
    for label, e in report.get("object_scene", {}).items():
        if isinstance(e, dict):
            print(
                f"{label:<16} max penetration {e['max_penetration_mm']:.3f} mm, skin moved "
                f"{e['max_skin_displacement_mm']:.2f} mm, {e['png']}"
            )


def main(
    bundle: Annotated[
        Path | None, typer.Option(help="Model bundle directory; default: build the generated face.")
    ] = None,
    tets: Annotated[
        int, typer.Option(help="Tets of the generated face when no bundle is given.")
    ] = 30000,
    out: Annotated[Path, typer.Option(help="Folder for the PNG frames and dynamics.json.")] = Path(
        "bench-dynamics"
    ),
    text: Annotated[str, typer.Option(help="The sentence espeak-ng speaks.")] = DEFAULT_TEXT,
    rate_wpm: Annotated[
        int, typer.Option(min=80, max=450, help="Speaking rate (250 wpm: phones ~60 ms).")
    ] = DEFAULT_RATE_WPM,
    rate_hz: Annotated[float, typer.Option(min=10, help="Frame rate of the signals, Hz.")] = 100.0,
    substeps: Annotated[
        int, typer.Option(min=1, help="Time steps per frame of the dynamic modes.")
    ] = 2,
    rayleigh_mass: Annotated[
        float, typer.Option(min=0, help="α of the damping D = αM + βK, 1/s.")
    ] = BENCH_RAYLEIGH[0],
    rayleigh_stiffness: Annotated[
        float, typer.Option(min=0, help="β of the damping D = αM + βK, s.")
    ] = BENCH_RAYLEIGH[1],
    press_mm: Annotated[
        float, typer.Option(min=0, help="How far the lollipop is pressed into the lips, mm.")
    ] = 1.0,
    objects: Annotated[bool, typer.Option(help="Also run the lollipop scene.")] = True,
) -> None:
    """Dynamic vs quasistatic forward simulation of fast synthesized speech: peak
    acceleration, RMS and peak jerk of the markers, factorizations and seconds per
    frame, converged frames; the lollipop scene with PNG frames. Writes OUT/dynamics.json."""
    with tempfile.TemporaryDirectory() as tmp:
        path = bundle if bundle is not None else build_generated_face(Path(tmp), tets)
        report = run_benchmark(
            path,
            out,
            text=text,
            rate_wpm=rate_wpm,
            rate_hz=rate_hz,
            substeps=substeps,
            rayleigh=(rayleigh_mass, rayleigh_stiffness),
            press_mm=press_mm,
            object_scene=objects,
        )
    print_table(report)
    (out / "dynamics.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'dynamics.json'}")


if __name__ == "__main__":
    typer.run(main)
