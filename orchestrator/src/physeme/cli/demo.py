"""``physeme demo``: the main job, end to end, on the project's own generated data.

The demo grows with the pipeline: each stage that has landed runs here, in
order, with its progress shown and its figures reported at the end.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.table import Table

from physeme.cli.common import OutputFormat, console, print_json
from physeme.errors import PhysemeError
from physeme.model.bundle import muscle_tet_centroids_mm, read_bundle
from physeme.model.generate import generate_face
from physeme.model.render import render_views
from physeme.settings import REPO_ROOT, find_executable
from physeme.v1 import worker_pb2 as pb
from physeme.worker.process import WorkerProcess, ping

app = typer.Typer(help="Run the end-to-end demo.")


@dataclass
class StageResult:
    """What one demo stage reports."""

    name: str
    seconds: float
    figures: dict[str, object] = field(default_factory=dict)


def _stage_worker(out: Path) -> dict[str, object]:
    with WorkerProcess() as worker:
        info = worker.info
        times = ping(worker, count=20)
    return {
        "worker_version": info.worker_version,
        "libraries": len(info.libraries),
        "median_round_trip_ms": round(sorted(times)[len(times) // 2] * 1e3, 3),
    }


#: The demo model's resolution (about this many tets; see physeme model generate).
DEMO_TETS = 30_000
#: The capture is simulated on a finer model of the same face than the one the
#: inverse uses, so the inverse is not validated on its own discretization.
DEMO_TRUTH_TETS = 60_000


def _stage_generate_face(out: Path) -> dict[str, object]:
    spec = generate_face(out / "face-spec", target_tets=DEMO_TETS)
    generate_face(out / "face-spec-fine", target_tets=DEMO_TRUTH_TETS)
    return {"muscles": len(spec.muscles), "markers": len(spec.markers)}


def _build(spec: Path, bundle: Path, tets: int) -> None:
    args = [str(find_executable("physeme-model")), "build", str(spec), str(bundle),
            "--tets", str(tets), "--force", "--output", "json"]  # fmt: skip
    result = subprocess.run(args, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise PhysemeError(f"building {bundle.name} failed: {result.stderr.strip()}")


def _stage_build_model(out: Path) -> dict[str, object]:
    bundle = out / "face-model"
    _build(out / "face-spec", bundle, DEMO_TETS)
    _build(out / "face-spec-fine", out / "face-model-fine", DEMO_TRUTH_TETS)
    model = read_bundle(bundle)
    render = render_views(
        out / "face-model.png",
        model.nodes_m * 1e3,
        model.skin_triangles,
        markers=model.marker_positions_m() * 1e3,
        rigid=model.marker_rigid,
        muscle_points=muscle_tet_centroids_mm(model),
        title=f"demo face model: {len(model.tets)} tets",
        skin_alpha=0.35,
    )
    fine = read_bundle(out / "face-model-fine")
    return {"tets": len(model.tets), "fine_tets": len(fine.tets), "render": str(render)}


def _stage_load_model(out: Path) -> dict[str, object]:
    with WorkerProcess() as worker:
        started = time.perf_counter()
        loaded = worker.request(pb.LoadModel(path=str(out / "face-model"))).model_loaded
        seconds = time.perf_counter() - started
    return {
        "free_nodes": loaded.free_nodes,
        "load_s": round(seconds, 3),
        "sha256": loaded.bundle_sha256[:12],
    }


#: Demo capture: the first corpus take only, and every DEMO_STRIDE-th frame inverted,
#: so the demo fits a 2-core machine (the full corpus is `physeme capture generate`).
DEMO_TAKES = 1
DEMO_STRIDE = 10


def _stage_capture(out: Path) -> dict[str, object]:
    from physeme.capture.generated import CaptureOptions, generate_capture

    takes = generate_capture(
        out / "capture",
        out / "face-model-fine",
        CaptureOptions(max_takes=DEMO_TAKES, include_heldout=False),
    )
    return {
        "takes": len(takes),
        "frames": sum(t.frames for t in takes),
        "c3d": str(takes[0].c3d_path),
    }


def _stage_invert(out: Path) -> dict[str, object]:
    from physeme.jobs.local import invert_capture

    c3d = next((out / "capture" / "corpus").glob("*.c3d"))
    run = invert_capture(c3d, out / "face-model", out / "inverse", stride=DEMO_STRIDE)
    truth = np.load(c3d.with_suffix(".truth.npz"))
    error = run.activations - truth["activations"][::DEMO_STRIDE]
    return {
        "frames": run.frames,
        "converged": run.converged,
        "marker_rms_mm": round(float(np.nanmedian(run.marker_rms_mm)), 3),
        "activation_rms_error": round(float(np.sqrt(np.mean(error**2))), 4),
        "plot": str(run.plot_path),
    }


STAGES: list[tuple[str, Callable[[Path], dict[str, object]]]] = [
    ("start a physeme-worker (protocol handshake + ping)", _stage_worker),
    ("generate the anatomical face (spec: surface, 39 muscles, markers)", _stage_generate_face),
    ("build the simulation models (TetGen; a finer one for the capture)", _stage_build_model),
    ("load the model into a worker", _stage_load_model),
    ("generate a speech capture on the fine model (espeak-ng, forward sim, C3D)", _stage_capture),
    ("invert the capture (Ceres per frame, analytic Jacobians)", _stage_invert),
]


def run_demo(out: Path) -> list[StageResult]:
    """Runs every stage that exists, in order, writing outputs under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    results: list[StageResult] = []
    for number, (name, stage) in enumerate(STAGES, start=1):
        started = time.perf_counter()
        with console.status(f"[{number}/{len(STAGES)}] {name}"):
            figures = stage(out)
        results.append(StageResult(name, time.perf_counter() - started, figures))
        console.print(f"[green]✓[/] [{number}/{len(STAGES)}] {name}")
    return results


@app.callback(invoke_without_command=True)
def demo(
    out: Annotated[Path, typer.Option(help="Where the demo writes its outputs.")] = (
        REPO_ROOT / "out" / "demo"
    ),
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Run the main job end to end on the project's own generated face model.

    Today this covers the stages that have landed (see the README's Status);
    each later stage (generated face, capture, inverse job, physeme store,
    synthesis) joins the same list.
    """
    results = run_demo(out)
    if output is OutputFormat.json:
        print_json([{"stage": r.name, "seconds": r.seconds, **r.figures} for r in results])
        return
    table = Table("stage", "seconds", "figures")
    for r in results:
        table.add_row(
            r.name, f"{r.seconds:.2f}", ", ".join(f"{k}={v}" for k, v in r.figures.items())
        )
    console.print(table)
    console.print(f"outputs: {out}")
