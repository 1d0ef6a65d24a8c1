"""``physeme bench ...``: benchmarks that print a table and write JSON (not tests)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from physeme.cli.common import OutputFormat, console, print_json
from physeme.errors import PhysemeError
from physeme.model import bench_build
from physeme.settings import find_executable
from physeme.worker import bench_dynamics

app = typer.Typer(help="Benchmarks: speed and memory, measured in one run on this machine.")

FEM_COLUMNS = (
    "tets",
    "dof",
    "assembly_s",
    "factor_s",
    "newton_iter_s",
    "frame_s",
    "frame_over_factor",
    "peak_mem_mb",
)


def _run_json(args: list[str]) -> dict[str, Any]:
    result = subprocess.run(args, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        tail = result.stderr.strip().splitlines()[-3:]
        raise PhysemeError(f"{Path(args[0]).name} failed ({result.returncode}): {' | '.join(tail)}")
    data: dict[str, Any] = json.loads(result.stdout)
    return data


INVERT_COLUMNS = (
    "variant",
    "jacobian",
    "tets",
    "frames",
    "noise_mm",
    "marker_rms_mm",
    "activation_rms",
    "equilibrium_marker_rms_mm",
    "median_frame_s",
    "p90_frame_s",
    "factor_s",
    "frame_over_factor",
    "cpu_frame_over_factor",
    "lm_iters",
    "newton_iters",
    "warm_lm_iters",
    "warm_newton_iters",
    "cold_median_frame_s",
    "peak_mem_mb",
)


def _finish(
    rows: list[dict[str, Any]],
    columns: tuple[str, ...],
    output: OutputFormat,
    json_out: Path | None,
) -> None:
    """Writes {"rows": [...]} to ``json_out`` if given, and prints it as JSON or a table."""
    report = {"rows": rows}
    if json_out is not None:
        json_out.write_text(json.dumps(report, indent=1))
    if output is OutputFormat.json:
        print_json(report)
        return
    table = Table(*columns)
    for row in rows:
        table.add_row(
            *(
                f"{row[c]:.4g}" if isinstance(row.get(c), float) else str(row.get(c, ""))
                for c in columns
            )
        )
    # Not a terminal (a log, a pipe): as wide as the columns need, not cut at 80.
    (console if console.is_terminal else Console(width=1000)).print(table)


@app.command("invert")
def invert_command(
    face: Annotated[
        list[int] | None,
        typer.Option(
            "--face",
            help="Approximate tet counts of the generated face (repeatable; the default is "
            "30000 and 100000). Each is generated and built once into --work and reused.",
        ),
    ] = None,
    tets: Annotated[
        list[int] | None,
        typer.Option(
            "--tets", help="Approximate tet counts of the face-like shell (repeatable, 8 muscles)."
        ),
    ] = None,
    bundle: Annotated[
        Path | None, typer.Option(help="Measure on this model bundle instead.")
    ] = None,
    work: Annotated[
        Path, typer.Option(help="Where the generated faces of --face are built and kept.")
    ] = Path("out/bench-invert"),
    frames: Annotated[int, typer.Option(min=2, help="Frames of the speech-like sequence.")] = 120,
    jacobian: Annotated[str, typer.Option(help="exact, once, reuse or all.")] = "reuse",
    variant: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            help="Option sets to measure, in one run (repeatable): 'default' (the inverse's "
            "defaults) and/or 'previous' (the defaults before secant-corrected predictions: "
            "equilibria to 3e-2 N, LM model-decrease tolerance 2e-2), for a before/after on "
            "the same machine state.",
        ),
    ] = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
    json_out: Annotated[Path | None, typer.Option(help="Also write the JSON to this file.")] = None,
) -> None:
    """Inverse per frame on a warm-started speech-like sequence (forward-simulated on the
    model, 0.5 mm marker noise): median/p90 seconds per frame, as a multiple of one
    factorization (goal ≤ 2.0), LM and Newton iterations (over all frames, and per warm
    frame), cold vs warm start, peak memory, per option set (--variant). By default on
    the generated face at ~30k and ~100k tets; each model runs in its own process."""
    binary = str(find_executable("physeme-bench-invert"))
    variants = variant or ["default"]
    for v in variants:
        if v not in ("default", "previous"):
            raise typer.BadParameter(f"--variant is 'default' or 'previous', got {v!r}")
    common = ["--frames", str(frames), "--jacobian", jacobian, "--output", "json"]
    for v in variants:
        common += ["--variant", v]
    runs: list[list[str]] = []
    if bundle:
        runs.append(["--bundle", str(bundle)])
    runs += [["--tets", str(n)] for n in tets or []]
    for n in face if face is not None else ([] if bundle or tets else [30_000, 100_000]):
        root = work / f"face-{n}"
        if not (root / "bundle" / "manifest.json").is_file():
            with console.status(f"generating and building the face at ~{n} tets in {root}"):
                bench_dynamics.build_generated_face(root, n)
        runs.append(["--bundle", str(root / "bundle")])
    rows: list[dict[str, Any]] = []
    for run in runs:
        with console.status(f"measuring {' '.join(run)}"):
            rows += _run_json([binary, *run, *common])["rows"]
    _finish(rows, INVERT_COLUMNS, output, json_out)


@app.command("fem")
def fem_command(
    tets: Annotated[
        list[int] | None,
        typer.Option("--tets", help="Approximate tet counts to measure (repeatable)."),
    ] = None,
    million: Annotated[bool, typer.Option(help="Also measure a ~1M-tet shell (slow).")] = False,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
    json_out: Annotated[Path | None, typer.Option(help="Also write the JSON to this file.")] = None,
) -> None:
    """FEM core on face-like shells: assembly, factorization, Newton iteration, a
    warm-started frame (seconds and as a multiple of one factorization; goal ≤ 1.5)
    and peak memory. Each size runs in its own process so peak memory is its own."""
    sizes = list(tets) if tets else [10_000, 100_000]
    if million:
        sizes.append(1_000_000)
    binary = str(find_executable("physeme-bench-fem"))
    rows: list[dict[str, Any]] = []
    for size in sizes:
        with console.status(f"measuring ~{size} tets"):
            rows += _run_json([binary, "--tets", str(size), "--output", "json"])["rows"]
    _finish(rows, FEM_COLUMNS, output, json_out)


# `physeme bench dynamics`: dynamic vs quasistatic forward simulation on a fast sentence.
app.command("dynamics")(bench_dynamics.main)
app.command("model")(bench_build.main)
