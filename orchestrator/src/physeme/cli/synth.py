"""``physeme synth``: new speech from audio + transcript, out of the physeme store."""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from physeme.cli.common import OutputFormat, StoreUrl, console, err_console, open_store, print_json
from physeme.errors import PhysemeError
from physeme.settings import REPO_ROOT

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from physeme.align.phones import PhoneTimeline
    from physeme.store.models import PhysemeSet

app = typer.Typer()
"""Holds the one command ``synth``; the root app merges it."""


def _timeline(
    audio: Path | None, text: str | None, phones: Path | None, pronounce: list[str]
) -> PhoneTimeline:
    from physeme.align import align, load_audio, read_timeline
    from physeme.cli.align import parse_pronunciation

    if phones is not None:
        return read_timeline(phones)
    if audio is None or text is None:
        raise typer.BadParameter("give --audio and --text (or --phones)")
    pronunciations = dict(parse_pronunciation(entry) for entry in pronounce)
    samples, rate = load_audio(audio)
    with err_console.status(f"Aligning {audio.name} ..."):
        return align((samples, rate), text, pronunciations=pronunciations)


def _set_model_path(session: Session, physeme_set: PhysemeSet) -> Path:
    from physeme.store.models import Job

    paths = {
        session.get(Job, job_id).model.path  # type: ignore[union-attr]
        for job_id in physeme_set.source_job_ids
        if session.get(Job, job_id) is not None
    }
    if len(paths) != 1:
        raise PhysemeError(
            f"physeme set v{physeme_set.version} was not solved on one model "
            f"({len(paths)} found); give --model"
        )
    return Path(paths.pop())


def _expression(value: str | None) -> str | dict[str, float] | None:
    if value is None:
        return None
    path = Path(value)
    if path.suffix == ".json" and path.is_file():
        try:
            data: Any = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise PhysemeError(f"{path}: not JSON ({err})") from None
        if isinstance(data, dict) and isinstance(data.get("fits"), list):
            if len(data["fits"]) != 1:
                raise PhysemeError(
                    f"{path}: holds {len(data['fits'])} fits; give one shape's "
                    "(physeme model fit-shape BUNDLE SHAPE --output json)"
                )
            data = data["fits"][0]
        if isinstance(data, dict) and isinstance(data.get("activations"), dict):
            data = data["activations"]
        numbers = isinstance(data, dict) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in data.values()
        )
        if not numbers:
            raise PhysemeError(
                f"{path}: expected a JSON object {{muscle: activation}} "
                "(or fit-shape's JSON, whose activations are one)"
            )
        return {str(k): float(v) for k, v in data.items()}
    return value


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:60] or "synth"


@app.command("synth", no_args_is_help=True)
def synth_command(
    audio: Annotated[
        Path | None,
        typer.Option(
            help="The speech to animate (WAV or anything libsndfile reads).",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    text: Annotated[str | None, typer.Option("--text", "-t", help="What is said.")] = None,
    phones: Annotated[
        Path | None,
        typer.Option(
            help="Phone timeline instead of aligning the audio (TextGrid, JSON, .lab) — "
            "e.g. an alignment corrected by hand.",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    pronounce: Annotated[
        list[str] | None,
        typer.Option(
            metavar="WORD=PHONES", help="Pronunciation the dictionary lacks (repeatable)."
        ),
    ] = None,
    model: Annotated[
        Path | None,
        typer.Option(
            help="Model bundle to simulate on (default: the one the physemes were solved on).",
            exists=True,
            file_okay=False,
        ),
    ] = None,
    set_version: Annotated[
        int | None, typer.Option("--set", help="Physeme set version (default: the current one).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: `out/synth/<text>`).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the selection (same seed, same result).")] = 0,
    rate: Annotated[
        float | None,
        typer.Option(min=1.0, help="Output frames per second (default: the physemes')."),
    ] = None,
    expression: Annotated[
        str | None,
        typer.Option(
            help="Add an expression: smile, frown, surprise, or a JSON file "
            "{muscle: activation} (a muscle's name sets all its fascicles; values in "
            "[-1, 1], changes from the neutral face), e.g. the JSON of one shape's "
            "model fit-shape."
        ),
    ] = None,
    expression_gain: Annotated[float, typer.Option(min=0.0, help="Scale of the expression.")] = 1.0,
    simulate: Annotated[
        bool, typer.Option(help="Forward-simulate (--no-simulate: the linear preview only).")
    ] = True,
    exr_size: Annotated[
        int, typer.Option(min=0, help="Displacement map texels per side (0: no EXR maps).")
    ] = 256,
    mode: Annotated[
        str,
        typer.Option(help="Time integration: quasistatic, backward_euler or newmark (dynamics)."),
    ] = "quasistatic",
    contact: Annotated[
        bool, typer.Option(help="Lip-lip and lip-teeth contact in the simulation.")
    ] = True,
    object_mesh: Annotated[
        Path | None,
        typer.Option(
            "--object",
            help="A rigid object in the mouth: OBJ, millimetres, model frame.",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    object_path: Annotated[
        Path | None,
        typer.Option(
            help="The object's trajectory: CSV tx_mm,ty_mm,tz_mm[,rx_deg,ry_deg,rz_deg], "
            "one row (still) or one per output frame.",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    object_on_jaw: Annotated[
        bool, typer.Option(help="The object's poses are relative to the jaw (it moves with it).")
    ] = False,
    obj: Annotated[bool, typer.Option(help="Write the OBJ sequence.")] = True,
    usd: Annotated[bool, typer.Option(help="Write sequence.usda.")] = True,
    store_url: StoreUrl = None,
    output: Annotated[
        OutputFormat, typer.Option(help="table for people, json (the report) for programs.")
    ] = OutputFormat.table,
) -> None:
    """Animate new speech: align the audio to its text, choose a physeme per phone from
    the store by simulated annealing, blend them, add head motion (and an expression),
    forward-simulate the face and write an OBJ sequence, sequence.usda, EXR displacement
    maps, an activation plot, a contact sheet, signal.npz and report.json."""
    from physeme.model.bundle import read_bundle
    from physeme.physemes import by_phone, load_current_physemes, load_set_physemes
    from physeme.store import make_session_factory
    from physeme.store.physemes import get_set_by_version
    from physeme.synth.expression import expression_vector
    from physeme.synth.pipeline import SynthOptions, synthesize
    from physeme.worker.process import WorkerProcess

    timeline = _timeline(audio, text, phones, pronounce or [])
    named = _expression(expression)
    engine = open_store(store_url)
    try:
        with make_session_factory(engine)() as session:
            if set_version is None:
                loaded = load_current_physemes(session)
                if loaded is None:
                    raise PhysemeError(
                        "the store has no current physeme set; run `physeme physemes rebuild`"
                    )
            else:
                loaded = load_set_physemes(session, get_set_by_version(session, set_version).id)
            physeme_set, physemes = loaded
            model_path = model or _set_model_path(session, physeme_set)
            set_facts = {"version": physeme_set.version, "physemes": len(physemes)}
    finally:
        engine.dispose()
    bundle = read_bundle(model_path)
    try:
        vector = None if named is None else expression_vector(named, bundle.muscle_names).numpy()
    except ValueError as err:
        raise PhysemeError(f"--expression: {err}") from None
    folder = out or REPO_ROOT / "out" / "synth" / _slug(text or timeline_name(phones))
    options = SynthOptions(
        forward_request=_forward_builder(mode, contact, object_mesh, object_path, object_on_jaw),
        rate_hz=rate,
        seed=seed,
        expression=vector,
        expression_gain=expression_gain,
        simulate=simulate,
        exr_size=exr_size,
        write_obj=obj,
        write_usd=usd,
    )
    folder.mkdir(parents=True, exist_ok=True)
    if audio is not None:
        shutil.copyfile(audio, folder / f"audio{audio.suffix.lower()}")
    context = {
        "text": text,
        "audio": None if audio is None else str(audio),
        "phones": timeline.model_dump(mode="json"),
        "physeme_set": set_facts,
        "expression": expression,
    }
    with (
        Progress(
            TextColumn("{task.description:>10}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err_console,
            transient=output is OutputFormat.json,
        ) as bars,
        WorkerProcess() as worker,
    ):
        tasks: dict[str, Any] = {}

        def progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bars.add_task(stage, total=total)
            bars.update(tasks[stage], completed=done, total=total)

        result = synthesize(
            timeline, by_phone(physemes), bundle, worker, folder, options, progress, context
        )
    if output is OutputFormat.json:
        print_json(result.report)
        return
    _print_summary(result.report, folder)


def _forward_builder(
    mode: str,
    contact: bool,
    object_mesh: Path | None,
    object_path: Path | None,
    on_jaw: bool,
) -> Callable[[Any, Any, float], Any]:
    """The synthesis' Forward request: the chosen time integration, contact and object."""
    import numpy as np

    from physeme.worker.forward import (
        Contact,
        ForwardMode,
        RigidObject,
        build_forward_request,
        read_obj,
        read_object_path,
    )
    from physeme.worker.simulate import with_tolerances

    try:
        forward_mode = ForwardMode(mode)
    except ValueError:
        raise typer.BadParameter(
            f"--mode {mode!r}: quasistatic, backward_euler or newmark"
        ) from None
    if object_path is not None and object_mesh is None:
        raise typer.BadParameter("--object-path needs --object")
    objects = []
    if object_mesh is not None:
        vertices, triangles = read_obj(object_mesh, scale=1e-3)
        poses = read_object_path(object_path) if object_path is not None else np.eye(4)
        objects.append(
            RigidObject(
                name=object_mesh.stem,
                vertices_m=vertices,
                triangles=triangles,
                poses=poses,
                attached_to="jaw" if on_jaw else "world",
            )
        )

    def build(activations: Any, jaw: Any, rate_hz: float) -> Any:
        return with_tolerances(
            build_forward_request(
                activations,
                jaw,
                mode=forward_mode,
                frame_rate_hz=rate_hz,
                contact=Contact() if contact else None,
                objects=objects,
            )
        )

    return build


def timeline_name(phones: Path | None) -> str:
    """A name for outputs made from a phones file."""
    return "synth" if phones is None else phones.stem


def _print_summary(report: dict[str, Any], folder: Path) -> None:
    table = Table("slot", "phone", "start (s)", "end (s)", "from take", "quality")
    for index, slot in enumerate(report["slots"], start=1):
        table.add_row(
            str(index),
            slot["phone"],
            f"{slot['start_s']:.3f}",
            f"{slot['end_s']:.3f}",
            slot["take"] or "—",
            "—" if slot["quality"] is None else f"{slot['quality']:.2f}",
        )
    console.print(table)
    sim = report.get("simulation")
    if sim:
        console.print(
            f"simulated {sim['frames']} frames ({sim['converged_frames']} converged, "
            f"{sim['seconds_per_frame']:.2f} s/frame); preview vs simulation "
            f"{sim['preview_vs_simulation_marker_rms_mm']:.2f} mm RMS"
        )
    console.print(f"outputs: {folder} (report.json, activations.png, contact_sheet.png)")
