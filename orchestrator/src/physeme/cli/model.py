"""``physeme model ...``: make and inspect face models."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from collections.abc import Iterable, Sequence
from contextlib import closing
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from rich.table import Table

from physeme.cli.common import (
    OutputFormat,
    StoreUrl,
    console,
    open_store,
    print_json,
    progress_bar,
)
from physeme.errors import PhysemeError
from physeme.model.bundle import muscle_tet_centroids_mm, read_bundle
from physeme.model.generate import (
    build_surface,
    generate_face,
    surface_spacing_for,
)
from physeme.model.render import render_views
from physeme.model.spec import REGIONS
from physeme.settings import find_executable

if TYPE_CHECKING:
    from physeme.model.fit import FailedFit, ShapeFit

app = typer.Typer(help="Make and inspect face models (anatomy specs and model bundles).")


@app.command("generate")
def generate_command(
    out: Annotated[Path, typer.Argument(help="Directory to write the anatomy spec into.")],
    tets: Annotated[
        int, typer.Option(min=1000, max=5_000_000, help="Resolution: about this many tets.")
    ] = 30000,
    seed: Annotated[int, typer.Option(help="Seed of the marker layout's jitter.")] = 0,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Write the generated anatomical face as an anatomy spec (anatomy.json + surface.obj).

    The face has lips with a mouth opening, nose, chin and cheeks, flesh 5–25 mm
    thick over a fixed maxilla/cranium interface and a jaw-driven mandible
    interface, 39 muscles and ~250 markers. A PNG (front and side: skin, muscles,
    markers) is written beside it as preview.png. Build the simulation model
    from it with `physeme-model build OUT BUNDLE --tets N`: any target from
    about 10,000 tets up is reached within ~15 %.
    """
    spec = generate_face(out, target_tets=tets, seed=seed)
    surface = build_surface(surface_spacing_for(tets))
    preview = render_views(
        out / "preview.png",
        surface.vertices,
        surface.faces[surface.regions == REGIONS.index("skin")],
        [(m.name, [np.array(f) for f in m.fibers]) for m in spec.muscles],
        np.array([m.position for m in spec.markers]),
        np.array([m.rigid for m in spec.markers]),
        title=f"generated face (spec for ~{tets} tets)",
    )
    summary = {
        "spec": str(out),
        "target_tets": tets,
        "surface_vertices": len(surface.vertices),
        "surface_triangles": len(surface.faces),
        "muscles": len(spec.muscles),
        "markers": len(spec.markers),
        "rigid_markers": sum(m.rigid for m in spec.markers),
        "preview": str(preview),
    }
    (out / "generate.json").write_text(json.dumps(summary, indent=1))
    if output is OutputFormat.json:
        print_json(summary)
    else:
        console.print(
            f"wrote {out}: {summary['muscles']} muscles, {summary['markers']} markers "
            f"({summary['rigid_markers']} rigid), surface of {summary['surface_triangles']} "
            f"triangles; preview {preview}"
        )


@app.command("info")
def info_command(
    bundle: Annotated[Path, typer.Argument(help="A model bundle directory (physeme-model build).")],
    render: Annotated[
        Path | None, typer.Option(help="Write front/side renders of the model to this PNG.")
    ] = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Counts and mesh quality of a model bundle (tets, nodes, muscles, markers, dihedral
    angles, radius-edge ratios, tets per muscle, node sets), and optionally a PNG of
    the skin, the muscles' tets (coloured) and the markers (rigid ones as squares)."""
    binary = find_executable("physeme-model")
    result = subprocess.run(
        [str(binary), "info", str(bundle), "--output", "json"],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise PhysemeError(
            result.stderr.strip().splitlines()[-1]
            if result.stderr
            else f"physeme-model info failed ({result.returncode})"
        )
    info = json.loads(result.stdout)
    if render is not None:
        model = read_bundle(bundle)
        render_views(
            render,
            model.nodes_m * 1e3,
            model.skin_triangles,
            markers=model.marker_positions_m() * 1e3,
            rigid=model.marker_rigid,
            muscle_points=muscle_tet_centroids_mm(model),
            title=f"{bundle.name}: {info['tets']} tets, {info['muscles']} muscles, "
            f"{info['markers']} markers",
            skin_alpha=0.35,
        )
        info["render"] = str(render)
    if output is OutputFormat.json:
        print_json(info)
        return
    table = Table("quantity", "value")
    for key, value in info.items():
        if isinstance(value, dict):
            continue
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)
    per_muscle = info.get("tets_per_muscle", {})
    if per_muscle:
        console.print("tets per muscle: " + ", ".join(f"{k} {v}" for k, v in per_muscle.items()))


@app.command("register")
def register_command(
    bundle: Annotated[Path, typer.Argument(help="A model bundle directory (physeme-model build).")],
    name: Annotated[
        str | None, typer.Option(help="Model name (default: the folder's name).")
    ] = None,
    store_url: StoreUrl = None,
) -> None:
    """Record a built model bundle in the store so jobs can use it (by id or content hash).
    The bundle is verified (manifest hash) first; registering it again is a no-op."""
    from physeme.jobs.intake import register_bundle
    from physeme.store import make_session_factory

    model = read_bundle(bundle)
    engine = open_store(store_url)
    with make_session_factory(engine).begin() as session:
        row, created = register_bundle(session, bundle, name)
        model_id = row.id
    engine.dispose()
    verb = "registered" if created else "already registered as"
    console.print(f"{verb} model {model_id} ({model.sha256[:12]}…, {len(model.tets)} tets)")


@app.command("import-ict")
def import_ict_command(
    ict_dir: Annotated[
        Path,
        typer.Argument(
            help="An ICT-FaceKit folder: generic_neutral_mesh.obj (and jawOpen.obj, whose "
            "lower teeth give the jaw hinge)."
        ),
    ],
    out: Annotated[Path, typer.Argument(help="Model bundle directory to write.")],
    tets: Annotated[
        int, typer.Option(min=1000, max=5_000_000, help="Resolution: about this many tets.")
    ] = 30000,
    spec: Annotated[
        Path | None,
        typer.Option(help="Where to write the anatomy spec (default: OUT-spec beside OUT)."),
    ] = None,
    force: Annotated[bool, typer.Option(help="Replace an existing bundle at OUT.")] = False,
    fascicles: Annotated[
        bool,
        typer.Option(
            "--fascicles/--whole-muscles",
            help="Drive each fibre of a fan muscle as its own fascicle "
            "(zygomaticus_major_1_l … _7_l; the orbicularis oris' and oculi's segments in "
            "parts along them, and the upper lip's levators' and the zygomatici's "
            "fascicles in two; 341 muscle actuators), or each muscle as one (53).",
        ),
    ] = True,
    fan_fibres: Annotated[
        int | None,
        typer.Option(
            min=1,
            max=9,
            show_default=False,
            help="Fibres across each fan muscle of the lower and mid face (default 7, "
            "IctOptions.fan_fibres; the brow's and the upper lid's levator carry at most "
            "3, the mentalis' and the incisivi's at most 5, the depressor septi's 1): 5 "
            "gives 269 muscle actuators, 3 gives 185. At 27k tets the narrowest of 7 hold "
            "1-2 tets; on coarser faces a fascicle crowded out by its neighbours takes the "
            "one tet nearest its fibre.",
        ),
    ] = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Import the ICT-FaceKit head as a face model: anatomy spec + model bundle.

    The skin is the ICT face (cut in front of the ears, above the neck; its vertices
    are ICT vertices at their ICT positions, mm), the bone interface an inward offset
    by the forensic soft-tissue depths, the mouth a slit through the lips, the lower
    face's inner surface the jaw interface; the generated face's 39 muscles are placed
    from the 68 landmarks (with the ICT face's own 8), each fibre of a fan driven
    on its own unless --whole-muscles; markers sit on ICT vertices and are named `ict_<vertex id>`,
    so `physeme model fit-shape` can read targets off any ICT expression mesh. A
    preview PNG is written into the spec directory.
    """
    from physeme.model.ict import IctOptions, import_ict

    options = IctOptions(fascicles=fascicles)
    if fan_fibres is not None:
        options = dataclasses.replace(options, fan_fibres=fan_fibres)
    made = import_ict(
        ict_dir,
        out,
        target_tets=tets,
        spec_dir=spec,
        force=force,
        options=options,
    )
    pressures = [p.name for p in made.face.spec.pressures]
    summary = {
        "bundle": str(made.bundle_dir),
        "spec": str(made.spec_dir),
        "tets": made.build.get("tets"),
        "nodes": made.build.get("nodes"),
        "muscles": len(made.face.spec.muscles),
        "pressures": pressures,
        "markers": len(made.face.spec.markers),
        "skin_vertices": len(np.unique(made.face.skin_faces)),
        "jaw_axis_point_mm": list(made.face.spec.jaw.tmj_axis_point),
        "preview": str(made.preview),
        "model_pb_sha256": made.build.get("model_pb_sha256"),
    }
    if output is OutputFormat.json:
        print_json(summary)
    else:
        console.print(
            f"wrote {out}: {summary['tets']} tets, {summary['muscles']} muscles"
            + "".join(f" + pressure actuator {name}" for name in pressures)
            + f", {summary['markers']} markers on ICT vertices; spec {made.spec_dir}, "
            f"preview {made.preview}"
        )


@app.command("fit-shape")
def fit_shape_command(
    bundle: Annotated[
        Path, typer.Argument(help="A model bundle imported by `physeme model import-ict`.")
    ],
    targets: Annotated[
        list[Path],
        typer.Argument(
            help="ICT-topology OBJs (e.g. ICT-FaceKit expression shapes), fitted one after "
            "the other.",
            metavar="TARGET",
        ),
    ],
    add: Annotated[
        list[Path] | None,
        typer.Option(
            "--add",
            help="Another ICT shape whose displacement from the neutral (the folder's "
            "generic_neutral_mesh.obj) is added to each TARGET's, as a blendshape rig "
            "combines them (repeatable): ICT's mouthClose is made to be used over jawOpen.",
        ),
    ] = None,
    weight: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="The combination's weight: its displacement from the neutral scaled by "
            "this, as a rig drives a shape part of the way (0.3: jawOpen with mouthClose "
            "is the lips sealed over a jaw a third open).",
        ),
    ] = 1.0,
    png: Annotated[
        Path | None,
        typer.Option(help="Where to write the picture of a single TARGET."),
    ] = None,
    png_dir: Annotated[
        Path,
        typer.Option(help="Folder for the pictures, TARGET-fit.png each (without --png)."),
    ] = Path("."),
    contact: Annotated[
        bool,
        typer.Option(
            help="Lip-lip and lip-teeth contact in the inverse's equilibria (10-20x slower)."
        ),
    ] = False,
    timeout_s: Annotated[
        float,
        typer.Option(min=1.0, help="Longest wait for one inverse solve, seconds."),
    ] = 600.0,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Fit static shapes: the muscle activations and jaw that best reproduce each TARGET.

    The markers' targets are TARGET's vertices at the markers' ICT ids (already in the
    head frame); one inverse solve gives activations and jaw. Prints rms_mm (fit vs
    target), displacement_rms_mm (target vs neutral), explained = 1 − rms/displacement
    and the activations (changes from the neutral: a muscle with a resting tone may relax
    below it, a negative activation), and writes a PNG of the target, the fit and the
    per-marker error. The fit is the equilibrium the inverse found; "from rest" is the
    one a forward solve from the neutral face reaches at the same activations (the
    flesh can have more than one).

    With several TARGETs the model is loaded once and they are fitted in turn (a
    progress bar on stderr); the table then has a row per shape and the mean, and the
    JSON is {"fits": [...], "failed": [...], "explained": {mean, min, max}}. A TARGET
    that cannot be fitted is reported and the others go on; the exit code is then 1.
    """
    from physeme.jobs.tasks import inverse_settings
    from physeme.model.fit import fit_shapes

    if png is not None and len(targets) > 1:
        raise typer.BadParameter(
            f"--png names one picture and there are {len(targets)} targets: use --png-dir",
            param_hint="--png",
        )
    stems = [t.stem for t in targets]
    repeated = sorted({stem for stem in stems if stems.count(stem) > 1})
    if png is None and repeated:
        raise typer.BadParameter(
            f"two targets named {repeated[0]}: their pictures would overwrite each other "
            "in --png-dir",
            param_hint="TARGET",
        )

    def picture(target: Path) -> Path:
        return png if png is not None else png_dir / f"{target.stem}-fit.png"

    fits = fit_shapes(
        bundle,
        targets,
        png_for=picture,
        settings=inverse_settings({"contact": contact}),
        reply_timeout_s=timeout_s,
        added=add or (),
        weight=weight,
    )
    with closing(fits):
        if len(targets) == 1:
            _print_one_fit(next(fits), output)
        else:
            _print_fits(bundle, targets, fits, add or (), weight, output)


def _measure(explained: float) -> str:
    """``explained`` for a table: "—" where the shape moves no marker (NaN)."""
    return f"{explained:.3f}" if np.isfinite(explained) else "—"


def _print_one_fit(result: ShapeFit | FailedFit, output: OutputFormat) -> None:
    """fit-shape's output for one target (its failure raised as the error it was)."""
    from physeme.model.fit import DEFAULT_SETTINGS, FailedFit, largest_changes

    if isinstance(result, FailedFit):
        raise result.error
    summary = result.summary()
    if output is OutputFormat.json:
        print_json(summary)
        return
    table = Table("quantity", "value")
    for key in ("rms_mm", "max_error_mm", "displacement_rms_mm", "explained"):
        value = summary[key]
        table.add_row(key, "— (the shape moves no marker)" if value is None else f"{value:.3f}")
    # The flesh may settle elsewhere from rest at the same activations (fit.py).
    table.add_row(
        "from rest: rms_mm, explained",
        f"{result.from_rest_rms_mm:.3f}, {_measure(result.from_rest_explained)}",
    )
    table.add_row("jaw opening (°)", f"{result.jaw_opening_deg:.2f}")
    left, right = result.jaw_slide_mm
    table.add_row("condyle slides (mm)", f"{left:.2f}, {right:.2f}")
    # At the cap the fit is usable (still improving, slowly), not a failed solve.
    cap = result.lm_iterations >= DEFAULT_SETTINGS["max_lm_iterations"]
    table.add_row(
        "status",
        f"{result.status} ({result.lm_iterations} LM iterations{', the cap' if cap else ''})",
    )
    console.print(table)
    active = ", ".join(
        f"{k} {v:+.2f}" for k, v in largest_changes(result.activations) if abs(v) >= 0.005
    )
    console.print(f"activations: {active or 'none of magnitude 0.005 or more'}")
    worst = ", ".join(
        f"{m['name']} {m['error_mm']:.2f} mm (moved {m['moved_mm']:.2f})"
        for m in summary["marker_errors"][:5]
    )
    console.print(f"worst markers: {worst}")
    console.print(f"picture: {result.png}")


def _print_fits(
    bundle: Path,
    targets: list[Path],
    fits: Iterable[ShapeFit | FailedFit],
    added: Sequence[Path],
    weight: float,
    output: OutputFormat,
) -> None:
    """fit-shape's output for several targets: a progress bar while they are fitted
    (and a line on stderr as each is done: a batch runs for many minutes), then the
    table (or JSON) of all; exit code 1 if any failed."""
    from rich.markup import escape

    from physeme.model.fit import FailedFit

    done: list[ShapeFit] = []
    failed: list[FailedFit] = []
    with progress_bar() as bar:
        task = bar.add_task(f"fitting {targets[0].name}", total=len(targets))
        for k, result in enumerate(fits):
            if isinstance(result, FailedFit):
                failed.append(result)
                bar.console.print(
                    f"{escape(result.target.stem)}: [red]failed[/red] ({escape(str(result.error))})"
                )
            else:
                done.append(result)
                bar.console.print(
                    f"{escape(result.target.stem)}: explained {_measure(result.explained)} "
                    f"(rms {result.rms_mm:.3f} mm of {result.displacement_rms_mm:.3f} mm "
                    f"moved, {result.seconds:.0f} s)"
                )
            following = f"fitting {targets[k + 1].name}" if k + 1 < len(targets) else "fitted"
            bar.update(task, advance=1, description=following)
    explained = [f.explained for f in done if np.isfinite(f.explained)]
    spread = (
        {
            "mean": float(np.mean(explained)),
            "min": float(np.min(explained)),
            "max": float(np.max(explained)),
        }
        if explained
        else None
    )
    if output is OutputFormat.json:
        print_json(
            {
                "model": str(bundle),
                "added": [str(p) for p in added],
                "weight": weight,
                "fits": [f.summary() for f in done],
                "failed": [f.summary() for f in failed],
                "explained": spread,
            }
        )
    else:
        _print_fits_table(bundle, done, added, weight, spread)
        for failure in failed:
            console.print(
                f"[red]failed[/red] {escape(str(failure.target))}: {escape(str(failure.error))}"
            )
    if failed:
        raise typer.Exit(1)


def _print_fits_table(
    bundle: Path,
    done: list[ShapeFit],
    added: Sequence[Path],
    weight: float,
    spread: dict[str, float] | None,
) -> None:
    """The table of several fits: a row per shape, the mean and the minimum."""
    from rich import box
    from rich.markup import escape

    if not done:
        return
    table = Table(
        "shape", "explained", "rms mm", "moved mm", "jaw °", "LM", "s",
        title=escape(
            f"fits with {bundle}"
            + (f" (+ {', '.join(p.name for p in added)})" if added else "")
            + (f" at weight {weight:g}" if weight != 1.0 else "")
        ),
        box=box.SIMPLE_HEAD,
    )  # fmt: skip
    for column in table.columns:
        column.no_wrap = True
    for f in done:
        # The LM iterations, and the solver's status where it did not converge.
        steps = str(f.lm_iterations) + ("" if f.status == "converged" else f" {f.status}")
        table.add_row(
            escape(f.target.stem), _measure(f.explained), f"{f.rms_mm:.3f}",
            f"{f.displacement_rms_mm:.3f}", f"{f.jaw_opening_deg:.1f}", steps,
            f"{f.seconds:.0f}",
        )  # fmt: skip
    measured = [f for f in done if np.isfinite(f.explained)]
    if spread is not None:
        table.add_section()
        table.add_row(f"mean of {len(measured)}", f"{spread['mean']:.3f}")
        table.add_row("min", f"{spread['min']:.3f}")
    console.print(table)
    if len(measured) < len(done):
        console.print("—: the shape moves no marker (left out of the mean)")
    console.print(escape(f"pictures: {', '.join(str(f.png) for f in done)}"))


@app.command("response")
def response_command(
    bundle: Annotated[
        Path, typer.Argument(help="A model bundle imported by `physeme model import-ict`.")
    ],
    targets: Annotated[
        list[Path], typer.Argument(help="ICT-topology OBJs (e.g. ICT-FaceKit expression shapes).")
    ],
    add: Annotated[
        list[Path] | None,
        typer.Option(
            "--add",
            help="A shape whose displacement from the neutral is added to every TARGET's "
            "(repeatable), as in fit-shape.",
        ),
    ] = None,
    weight: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Every combination's weight, as in fit-shape.",
        ),
    ] = 1.0,
    amplitude: Annotated[
        float,
        typer.Option(min=0.01, max=1.0, help="Activation each actuator's response is solved at."),
    ] = 0.5,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """How much of each TARGET the model's actuators can explain at all (minutes, not
    the hour of the fits).

    Solves each actuator's response alone at rest (and the jaw's opening and slides),
    then for each TARGET the bounded linear least squares of its displacement against
    them: `explained` within the model's activation ranges, and with every activation
    in [-1, 1] (what more relaxation or force could add). The fits of fit-shape come
    close to the first: a change to the model that does not raise it will not raise
    the fits.
    """
    from physeme.model.fit import combined_target_mm, target_markers_mm
    from physeme.model.response import JAW_PARAMETERS, actuator_responses, explained

    model = read_bundle(bundle)
    shapes = [
        (path, target_markers_mm(model, combined_target_mm(path, add or (), weight), path))
        for path in targets
    ]
    with progress_bar() as bar:
        task = bar.add_task("actuator responses", total=None)
        responses = actuator_responses(
            bundle,
            amplitude,
            on_column=lambda done, total: bar.update(task, completed=done, total=total),
        )
    rows: list[dict[str, Any]] = []
    for path, target_mm in shapes:
        in_range, _ = explained(responses, target_mm)
        whole, _ = explained(responses, target_mm, whole_range=True)
        moved = np.linalg.norm(target_mm - responses.neutral_mm, axis=1)
        rows.append(
            {
                "target": str(path),
                "displacement_rms_mm": float(np.sqrt(np.mean(moved**2))),
                "explained": in_range,
                "explained_whole_range": whole,
            }
        )
    summary = {
        "model": str(bundle),
        "added": [str(p) for p in add or ()],
        "actuators": len(responses.names) - len(JAW_PARAMETERS),
        "amplitude": amplitude,
        "seconds": responses.seconds,
        "targets": rows,
    }
    if output is OutputFormat.json:
        print_json(summary)
        return
    table = Table(
        title=f"linear ceiling of {bundle} ({summary['actuators']} actuators + jaw, "
        f"responses in {responses.seconds:.0f} s)"
    )
    for column in ("target", "moved (mm RMS)", "explained", "activations in [-1, 1]"):
        table.add_column(column, justify="left" if column == "target" else "right")
    for row in rows:
        table.add_row(
            Path(row["target"]).name,
            f"{row['displacement_rms_mm']:.2f}",
            f"{row['explained']:.3f}",
            f"{row['explained_whole_range']:.3f}",
        )
    console.print(table)


@app.command("import-artisynth")
def import_artisynth_command(
    directory: Annotated[
        Path,
        typer.Argument(
            help="The ArtiSynth Badin face folder (face.node, face.elem, fibres, node sets)."
        ),
    ],
    out: Annotated[Path, typer.Argument(help="Model bundle directory to write.")],
    tets: Annotated[
        int | None,
        typer.Option(
            min=1000,
            max=5_000_000,
            help="Re-mesh the boundary with TetGen at about this many tets (physeme-model "
            "build). Default: split the original hexahedra and wedges into tets.",
            show_default=False,
        ),
    ] = None,
    quality: Annotated[
        float,
        typer.Option(min=1.1, help="With --tets: TetGen's radius-edge bound (lower = more tets)."),
    ] = 3.0,
    muscle_radius_mm: Annotated[
        float, typer.Option(min=0.5, max=20.0, help="Tube radius around the fibres, mm.")
    ] = 6.0,
    seed: Annotated[int, typer.Option(help="Seed of the marker layout's jitter.")] = 0,
    spec: Annotated[
        Path | None,
        typer.Option(help="With --tets: keep the anatomy spec given to the builder here."),
    ] = None,
    force: Annotated[bool, typer.Option(help="Replace an existing bundle at OUT.")] = False,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
) -> None:
    """Import the ArtiSynth (Badin) FEM face of a real speaker as a model bundle.

    11 left-side muscles from the fibre polylines, mirrored to the right (22), jaw
    and fixed node sets from the attachment lists, the jaw frame from the mandible
    mesh, ~300 skin markers; in Physeme's face frame (x left, y up, z forward,
    metres). Without --tets the original 6,342 elements become ~37k tets on the
    original 8,720 nodes; with --tets N the same boundary, muscles and node sets
    are re-meshed by TetGen (at quality 3 the coarsest is ~43k tets).
    """
    from physeme.model.artisynth import import_artisynth

    if spec is not None and tets is None:
        raise PhysemeError("--spec needs --tets (the original elements need no anatomy spec)")
    with console.status("importing the ArtiSynth face…"):
        summary = import_artisynth(
            directory,
            out,
            tets=tets,
            radius_mm=muscle_radius_mm,
            seed=seed,
            spec_dir=spec,
            overwrite=force,
            quality=quality,
        )
    data = summary.as_dict()
    if output is OutputFormat.json:
        print_json(data)
        return
    console.print(
        f"wrote {summary.bundle} ({summary.method}): {summary.tets} tets on {summary.nodes} "
        f"nodes from {summary.source_elements} elements ({summary.source_wedges} wedges) on "
        f"{summary.source_nodes} nodes; {summary.muscles} muscles, {summary.markers} markers "
        f"({summary.rigid_markers} rigid), {summary.fixed_nodes} fixed and "
        f"{summary.jaw_nodes} jaw nodes"
    )
