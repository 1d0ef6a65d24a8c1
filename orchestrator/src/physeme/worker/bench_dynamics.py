"""Benchmark of dynamic against quasistatic forward simulation on a fast sentence.

What it measures, on one face model (a built bundle, or the generated face
built on the fly):

* a fast speech-like activation and jaw signal (phone targets every 60 ms,
  smoothstep transitions, 100 Hz; see :func:`fast_sentence`) simulated
  quasistatically, with backward Euler and with Newmark;
* per mode: RMS and peak jerk (third time derivative) and peak acceleration
  of the marker paths (finite differences at the frame rate), seconds per
  frame, and the cost per frame as a multiple of one Cholesky factorization
  (seconds per frame / mean seconds of one factorization of that run);
* PNG frames of the face with and without a rigid object (a lollipop pressed
  against the lips, contact on), and the deepest penetration left.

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

# Muscle groups of the generated face by name prefix, per articulatory gesture.
_GESTURES: dict[str, dict[str, float]] = {
    "closure": {"orbicularis_oris": 0.6, "mentalis": 0.3},
    "round": {"orbicularis_oris": 0.45, "buccinator": 0.1},
    "spread": {"risorius": 0.5, "zygomaticus_major": 0.35, "buccinator": 0.3},
    "open": {"depressor_labii": 0.4, "depressor_anguli": 0.25, "platysma": 0.2},
    "raise": {"levator_labii_superioris": 0.45, "zygomaticus_minor": 0.3},
}
# (gesture, jaw opening degrees) per phone class, cycled through the sentence.
_PHONES: list[tuple[str, float]] = [
    ("closure", 0.5),
    ("open", 9.0),
    ("spread", 4.0),
    ("round", 3.0),
    ("raise", 6.0),
    ("closure", 0.5),
    ("open", 11.0),
    ("round", 2.5),
    ("spread", 5.0),
    ("open", 8.0),
]


def fast_sentence(
    muscle_names: list[str], phones: int = 20, phone_s: float = 0.06, rate_hz: float = 100.0
) -> tuple[FloatArray, FloatArray]:
    """Activations (F × #muscles) and jaw (F × 3: rad, m, m) of a fast sentence.

    Each phone holds a gesture target (muscle groups by name prefix, jaw
    opening); consecutive targets blend with a smoothstep over the phone, so
    a new target is reached every ``phone_s`` seconds. Starts and ends at rest.
    """
    targets = np.zeros((phones + 2, len(muscle_names)))
    jaw_deg = np.zeros(phones + 2)
    for p in range(phones):
        gesture, opening = _PHONES[p % len(_PHONES)]
        for prefix, level in _GESTURES[gesture].items():
            for i, name in enumerate(muscle_names):
                if name.startswith(prefix):
                    targets[p + 1, i] = level
        jaw_deg[p + 1] = opening
    frames = round((phones + 1) * phone_s * rate_hz) + 1
    t = np.arange(frames) / rate_hz
    u = t / phone_s
    k = np.minimum(np.floor(u).astype(int), phones)
    s = u - k
    w = s * s * (3 - 2 * s)
    activations = targets[k] + w[:, None] * (targets[k + 1] - targets[k])
    opening = jaw_deg[k] + w * (jaw_deg[k + 1] - jaw_deg[k])
    jaw = np.column_stack([np.radians(opening), np.zeros(frames), np.zeros(frames)])
    return np.clip(activations, 0.0, 1.0), jaw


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


def mouth_front(model: ModelBundle) -> FloatArray:
    """The most forward skin point near the mouth centre (x, y within 6 mm), metres."""
    nodes = model.nodes_m[np.unique(model.skin_triangles)]
    near = nodes[(np.abs(nodes[:, 0]) < 0.006) & (np.abs(nodes[:, 1]) < 0.006)]
    front: FloatArray = near[np.argmax(near[:, 2])]
    return front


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


def _build_generated_face(root: Path, tets: int) -> Path:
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
        timeout=900,
    )
    return root / "bundle"


def run_benchmark(
    bundle: Path, out: Path, phones: int = 20, rate_hz: float = 100.0, substeps: int = 4
) -> dict[str, Any]:
    """Runs the three modes and the object scene; writes PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    model = read_bundle(bundle)
    activations, jaw = fast_sentence(model.muscle_names, phones=phones, rate_hz=rate_hz)
    report: dict[str, Any] = {
        "bundle": str(bundle),
        "frames": len(activations),
        "rate_hz": rate_hz,
        "phone_ms": 60.0,
        "substeps": substeps,
        "modes": {},
    }
    with WorkerProcess() as worker:
        loaded = worker.request(pb.LoadModel(path=str(bundle))).model_loaded
        report["tets"] = loaded.tets
        report["nodes"] = loaded.nodes
        results: dict[str, ForwardResult] = {}
        for mode in ForwardMode:
            request = build_forward_request(
                activations,
                jaw,
                mode=mode,
                frame_rate_hz=rate_hz,
                dynamics=Dynamics(substeps=substeps),
            )
            started = time.perf_counter()
            result = run_forward(worker, request, timeout_per_frame_s=600)
            results[mode.value] = result
            entry = {**motion_statistics(result.markers_m, rate_hz), **cost_statistics(result)}
            entry["wall_seconds"] = time.perf_counter() - started
            report["modes"][mode.value] = entry
        # The object scene: a lollipop pushed 4 mm into the lips and back, contact on.
        front = mouth_front(model)
        ball, triangles = lollipop()
        frames = 24
        depth = 0.004 * np.sin(np.linspace(0.0, np.pi, frames))
        poses = np.stack([pose(front + np.array([0.0, 0.0, 0.008 + 0.0005 - d])) for d in depth])
        candy = RigidObject(name="lollipop", vertices_m=ball, triangles=triangles, poses=poses)
        rest_a = np.zeros((frames, len(model.muscle_names)))
        rest_j = np.zeros((frames, 3))
        scene: dict[str, Any] = {}
        for label, objects in (("without_object", []), ("with_object", [candy])):
            request = build_forward_request(
                rest_a,
                rest_j,
                mode=ForwardMode.BACKWARD_EULER,
                frame_rate_hz=rate_hz,
                dynamics=Dynamics(substeps=substeps),
                contact=Contact(),
                objects=objects,
            )
            result = run_forward(worker, request, timeout_per_frame_s=600)
            peak = frames // 2
            png = render_frame(
                out / f"lollipop_{label}.png",
                model,
                result,
                peak,
                candy if objects else None,
                f"{label.replace('_', ' ')}, frame {peak}",
            )
            lips = np.linalg.norm(result.skin_m[peak] - result.skin_m[0], axis=1).max()
            scene[label] = {
                "png": str(png),
                "max_penetration_mm": float(result.max_penetration_m.max() * 1e3),
                "max_skin_displacement_mm": float(lips * 1e3),
                "failed_frames": result.failed_frames,
                **cost_statistics(result),
            }
        report["object_scene"] = scene
    return report


def print_table(report: dict[str, Any]) -> None:
    """The benchmark's numbers as a plain-text table."""
    print(
        f"{report['frames']} frames at {report['rate_hz']:g} Hz (phones 60 ms), "
        f"{report['tets']} tets, {report['substeps']} substeps per frame"
    )
    header = (
        f"{'mode':<16}{'peak acc m/s²':>15}{'rms jerk m/s³':>15}{'peak jerk m/s³':>16}"
        f"{'s/frame':>10}{'× factor':>10}{'fact/frame':>12}"
    )
    print(header)
    for mode, e in report["modes"].items():
        print(
            f"{mode:<16}{e['peak_acceleration_m_s2']:>15.3f}{e['rms_jerk_m_s3']:>15.1f}"
            f"{e['peak_jerk_m_s3']:>16.1f}{e['seconds_per_frame']:>10.3f}"
            f"{e['cost_in_factorizations']:>10.1f}{e['factorizations_per_frame']:>12.1f}"
        )
    for label, e in report.get("object_scene", {}).items():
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
    phones: Annotated[
        int, typer.Option(min=3, help="Phones in the fast sentence (60 ms each).")
    ] = 20,
    substeps: Annotated[
        int, typer.Option(min=1, help="Time steps per frame of the dynamic modes.")
    ] = 4,
) -> None:
    """Dynamic vs quasistatic forward simulation: jerk, peak acceleration, cost; object PNGs."""
    with tempfile.TemporaryDirectory() as tmp:
        path = bundle if bundle is not None else _build_generated_face(Path(tmp), tets)
        report = run_benchmark(path, out, phones=phones, substeps=substeps)
    print_table(report)
    (out / "dynamics.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'dynamics.json'}")


if __name__ == "__main__":
    typer.run(main)
