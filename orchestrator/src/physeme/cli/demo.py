"""``physeme demo``: the main job, end to end, on the project's own generated data.

The demo grows with the pipeline: each stage that has landed runs here, in
order, with its progress shown and its figures reported at the end.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.table import Table

from physeme.cli.common import OutputFormat, console, err_console, print_json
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


#: The held-out word the demo synthesizes (two bilabials: closure is checked on both).
DEMO_WORD = "mobile"
#: Capture rate of the demo: every other sample of the 120 Hz speech signals, so the
#: demo fits its time budget on a 2-core machine (``--full``: 120 Hz).
DEMO_RATE_HZ = 60.0
#: Local worker processes of the inverse job.
DEMO_WORKERS = 2


@dataclass(frozen=True)
class DemoPlan:
    """What the demo captures, inverts and synthesizes, and at which resolutions.

    Attributes:
        tets: The inverse's and the synthesis' model, about this many tets.
        truth_tets: The capture is simulated on a finer model of the same face, so the
            inverse is not validated on its own discretization; None: on the same model
            (only for quick checks).
    """

    word: str
    rate_hz: float
    corpus_words: tuple[str, ...]
    word_phones: tuple[str, ...]
    tets: int = 30_000
    truth_tets: int | None = 40_000


def plan_corpus(out: Path, word: str, rate_hz: float, **resolution: int | None) -> DemoPlan:
    """The smallest set of corpus words that covers every phone of ``word``.

    The held-out word's phones are what espeak-ng says for it (its own take's timeline);
    words are chosen greedily (most uncovered phones first, fewer phones on ties) from the
    demo corpus, each spoken twice, so every phone of the word has candidates to anneal.
    """
    from physeme.capture.speech import generate_speech_takes
    from physeme.capture.speech.corpus import corpus_words

    takes = generate_speech_takes(
        out / "plan", words=(), heldout=(word,), plot=False, include_heldout=True
    )
    phones = [i.phone for i in takes[0].timeline.intervals if not i.phone.is_pause]
    needed = set(phones)
    chosen: list[str] = []
    candidates = list(corpus_words("demo"))
    while needed:
        best = max(candidates, key=lambda w: (len(needed & set(w.phones)), -len(w.phones)))
        if not needed & set(best.phones):
            missing = ", ".join(sorted(p.value for p in needed))
            raise PhysemeError(f"no demo corpus word has {missing} (needed for {word!r})")
        chosen.append(best.text)
        needed -= set(best.phones)
        candidates.remove(best)
    return DemoPlan(word, rate_hz, tuple(chosen), tuple(p.value for p in phones), **resolution)  # type: ignore[arg-type]


def truth_model(out: Path, plan: DemoPlan) -> Path:
    """The bundle the capture is simulated on."""
    return out / ("face-model" if plan.truth_tets is None else "face-model-fine")


def _stage_generate_face(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    spec = generate_face(out / "face-spec", target_tets=plan.tets)
    if plan.truth_tets is not None:
        generate_face(out / "face-spec-fine", target_tets=plan.truth_tets)
    return {"muscles": len(spec.muscles), "markers": len(spec.markers)}


def _build(spec: Path, bundle: Path, tets: int) -> None:
    args = [str(find_executable("physeme-model")), "build", str(spec), str(bundle),
            "--tets", str(tets), "--force", "--output", "json"]  # fmt: skip
    result = subprocess.run(args, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise PhysemeError(f"building {bundle.name} failed: {result.stderr.strip()}")


def _stage_build_model(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    bundle = out / "face-model"
    _build(out / "face-spec", bundle, plan.tets)
    if plan.truth_tets is not None:
        _build(out / "face-spec-fine", out / "face-model-fine", plan.truth_tets)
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
    fine = read_bundle(truth_model(out, plan))
    return {"tets": len(model.tets), "truth_tets": len(fine.tets), "render": str(render)}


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


def _stage_capture(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    from physeme.capture.generated import CaptureOptions, generate_capture

    takes = generate_capture(
        out / "capture",
        truth_model(out, plan),
        CaptureOptions(words=plan.corpus_words, heldout=(plan.word,), rate_hz=plan.rate_hz),
        progress=lambda name, done, total: report(f"simulating {name}", done + 1, total),
    )
    corpus = [t for t in takes if t.split == "corpus"]
    return {
        "words": " ".join(plan.corpus_words),
        "takes": len(corpus),
        "frames": sum(t.frames for t in corpus),
        "rate_hz": plan.rate_hz,
        "heldout": plan.word,
        "not_converged": sum(t.failed_frames for t in takes),
    }


def _demo_store(out: Path) -> tuple[Any, Any]:
    from pydantic import SecretStr

    from physeme.store import StoreSettings, make_engine, make_session_factory, upgrade_to_head

    settings = StoreSettings(url=SecretStr(f"sqlite:///{out / 'store.db'}"), data_dir=out / "store")
    engine = make_engine(settings=settings)
    upgrade_to_head(engine)
    return settings, make_session_factory(engine)


def _stage_invert(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    from physeme.jobs.executors import make_executor
    from physeme.jobs.intake import import_capture_files, register_bundle
    from physeme.jobs.runner import JobRunner
    from physeme.jobs.states import JobState
    from physeme.store import JobProgress, create_job, job_progress

    settings, sessions = _demo_store(out)
    c3ds = sorted((out / "capture" / "corpus").glob("*.c3d"))
    with sessions.begin() as session:
        model, _ = register_bundle(session, out / "face-model", name="demo-face")
        imported = import_capture_files(
            session, c3ds, settings.data_dir / "takes", name="demo-capture"
        )
        job, _ = create_job(
            session,
            idempotency_key=f"demo-inverse-{model.content_hash[:16]}-{imported.capture.content_hash[:16]}",
            kind="inverse",
            model_id=model.id,
            capture_id=imported.capture.id,
            take_ids=[t.id for t in imported.capture.takes],
        )
        job_id = job.id

    def show(progress: JobProgress) -> None:
        report(
            f"job {job_id}: solving frames",
            progress.frames_done + progress.frames_failed,
            max(1, progress.frames_total),
        )

    with make_executor("local", DEMO_WORKERS) as pool:
        state = JobRunner(sessions, pool).run_job(job_id, on_progress=show)
    with sessions() as session:
        final = job_progress(session, job_id)
    if state is not JobState.COMPLETED:
        raise PhysemeError(f"the inverse job {job_id} ended {state}")
    truth_error = _activation_error(out, sessions, job_id)
    return {
        "job": job_id,
        "frames": final.frames_total,
        "failed": final.frames_failed,
        "marker_rms_mm": None if final.residual is None else round(final.residual.mean, 3),
        "activation_rms_error": round(truth_error, 4),
    }


def _activation_error(out: Path, sessions: Any, job_id: int) -> float:
    """RMS of solved − true activations over every frame of the job's takes."""
    from physeme.physemes.sources import inputs_from_store

    with sessions() as session:
        inputs = inputs_from_store(session, out / "capture" / "corpus")
    errors = []
    for take in inputs.takes:
        name = take.signals.take.split("/")[-1]
        truth = np.load(out / "capture" / "corpus" / f"{name}.truth.npz")["activations"]
        errors.append((np.asarray(take.signals.activations) - truth).ravel())
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def _stage_physemes(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    from physeme.physemes import rebuild
    from physeme.physemes.sources import inputs_from_store

    _, sessions = _demo_store(out)
    with sessions() as session:
        inputs = inputs_from_store(session)  # the labels imported with the takes
    outcome = rebuild(sessions, inputs, progress=lambda message: report(message, 0, 0))
    if outcome.status == "failed":
        raise PhysemeError(f"the physeme rebuild failed validation: {outcome.report}")
    return {
        "version": outcome.version,
        "physemes": outcome.physemes,
        "status": outcome.status,
        "skipped": len(outcome.skipped),
    }


def _stage_synthesize(out: Path, plan: DemoPlan, report: Report) -> dict[str, object]:
    from physeme.align import align, load_audio
    from physeme.physemes import by_phone, load_current_physemes
    from physeme.synth.evaluate import compare_with_truth
    from physeme.synth.pipeline import SynthOptions, synthesize

    heldout = next((out / "capture" / "heldout").glob(f"*_{plan.word}_heldout.wav"))
    timeline = align(load_audio(heldout), plan.word)
    _, sessions = _demo_store(out)
    with sessions() as session:
        loaded = load_current_physemes(session)
    if loaded is None:
        raise PhysemeError("the physeme store has no current set")
    physeme_set, physemes = loaded
    model = read_bundle(out / "face-model")
    with WorkerProcess() as worker:
        result = synthesize(
            timeline,
            by_phone(physemes),
            model,
            worker,
            out / "synth" / plan.word,
            SynthOptions(rate_hz=plan.rate_hz),
            progress=report,
            context={"text": plan.word, "audio": str(heldout), "physeme_set": physeme_set.version},
        )
    comparison = compare_with_truth(result, model, heldout.with_suffix(".truth.npz"))
    (out / "synth" / plan.word / "comparison.json").write_text(
        json.dumps(comparison.to_json(), indent=1)
    )
    closed = comparison.bilabials_closed
    return {
        "word": plan.word,
        "phones": " ".join(i.phone.value for i in timeline.intervals),
        "frames": comparison.frames,
        "marker_rms_mm": round(comparison.marker_rms_mm, 3),
        "truth_motion_rms_mm": round(comparison.truth_motion_rms_mm, 3),
        "bilabials_closed": f"{closed}/{len(comparison.bilabials)}",
        "min_gaps_mm": " ".join(
            f"{b['phone']}:{b['synth_min_gap_mm']}(truth {b['truth_min_gap_mm']})"
            for b in comparison.bilabials
        ),
        "outputs": str(out / "synth" / plan.word),
    }


#: Reports a stage's inner progress: (what, done, total); total 0 = no bar.
Report = Callable[[str, int, int], None]
Stage = Callable[[Path, DemoPlan, Report], dict[str, object]]


def _simple(stage: Callable[[Path], dict[str, object]]) -> Stage:
    return lambda out, plan, report: stage(out)


STAGES: list[tuple[str, Stage]] = [
    ("start a physeme-worker (protocol handshake + ping)", _simple(_stage_worker)),
    ("generate the anatomical face (spec: surface, 39 muscles, markers)", _stage_generate_face),
    ("build the simulation models (TetGen; a finer one for the capture)", _stage_build_model),
    ("load the model into a worker", _simple(_stage_load_model)),
    ("generate the speech capture on the fine model (espeak-ng, forward sim, C3D)", _stage_capture),
    ("invert the capture: an inverse job on the local executor (Ceres per frame)", _stage_invert),
    ("rebuild the physeme store from the job's results", _stage_physemes),
    ("synthesize the held-out word from its audio and compare with its truth", _stage_synthesize),
]


def run_demo(out: Path, plan: DemoPlan | None = None) -> list[StageResult]:
    """Runs every stage, in order, writing outputs under ``out``."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
    )

    out.mkdir(parents=True, exist_ok=True)
    plan = plan or plan_corpus(out, DEMO_WORD, DEMO_RATE_HZ)
    results: list[StageResult] = []
    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
    ) as bars:
        for number, (name, stage) in enumerate(STAGES, start=1):
            title = f"[{number}/{len(STAGES)}] {name}"
            task = bars.add_task(title, total=None)

            def report(
                what: str, done: int, total: int, task: Any = task, title: str = title
            ) -> None:
                bars.update(
                    task, description=f"{title}: {what}", completed=done, total=total or None
                )

            started = time.perf_counter()
            figures = stage(out, plan, report)
            results.append(StageResult(name, time.perf_counter() - started, figures))
            bars.update(
                task,
                description=f"[green]✓[/] [{number}/{len(STAGES)}] {name}",
                completed=1,
                total=1,
            )
    return results


@app.callback(invoke_without_command=True)
def demo(
    out: Annotated[Path, typer.Option(help="Where the demo writes its outputs.")] = (
        REPO_ROOT / "out" / "demo"
    ),
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
    full: Annotated[
        bool, typer.Option(help="The full-rate run: the capture at 120 Hz (about twice as long).")
    ] = False,
    word: Annotated[
        str, typer.Option(help="The held-out word to synthesize (one of the capture's).")
    ] = DEMO_WORD,
) -> None:
    """Run the main job end to end on the project's own generated face model.

    Generates the face and a finer twin, a speech capture of the corpus words that cover
    a held-out word (simulated on the fine model), inverts it as a job on the local
    executor, rebuilds the physeme store from the job's results, synthesizes the
    held-out word from its own audio and transcript on the coarse model, and compares
    it with the word's ground truth (marker RMS, lip closure on the bilabials)."""
    plan = plan_corpus(out, word, 120.0 if full else DEMO_RATE_HZ)
    results = run_demo(out, plan)
    if output is OutputFormat.json:
        print_json([{"stage": r.name, "seconds": r.seconds, **r.figures} for r in results])
        return
    table = Table("stage", "seconds", "figures")
    for r in results:
        table.add_row(
            r.name, f"{r.seconds:.2f}", ", ".join(f"{k}={v}" for k, v in r.figures.items())
        )
    console.print(table)
    synth = results[-1].figures
    console.print(
        f"[bold]{synth['word']}[/]: synthesized vs truth {synth['marker_rms_mm']} mm RMS "
        f"(the truth moves {synth['truth_motion_rms_mm']} mm RMS), bilabials closed "
        f"{synth['bilabials_closed']}; total {sum(r.seconds for r in results) / 60:.1f} min"
    )
    console.print(
        f"pictures: {out / 'face-model.png'}, {synth['outputs']}/activations.png, "
        f"{synth['outputs']}/contact_sheet.png; report: {synth['outputs']}/report.json"
    )
