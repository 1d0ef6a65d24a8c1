"""``physeme model ...``: make and inspect face models."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from physeme.cli.common import OutputFormat, console, print_json
from physeme.model.generate import build_surface, generate_face, surface_spacing_for
from physeme.model.render import render_views
from physeme.model.spec import REGIONS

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
    from it with `physeme-model build OUT BUNDLE --tets N`.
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
