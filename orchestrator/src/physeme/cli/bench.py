"""``physeme bench ...``: benchmarks that print a table and write JSON (not tests)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Annotated, Any

import typer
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
    console.print(table)


@app.command("invert")
def invert_command(
    tets: Annotated[
        list[int] | None,
        typer.Option("--tets", help="Approximate tet counts of the face-like shell (repeatable)."),
    ] = None,
    bundle: Annotated[
        Path | None, typer.Option(help="Measure on this model bundle instead.")
    ] = None,
    frames: Annotated[int, typer.Option(min=2, help="Frames of the speech-like sequence.")] = 120,
    jacobian: Annotated[str, typer.Option(help="exact, once, reuse or all.")] = "reuse",
    variant: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            help="Option sets to measure, in one run (repeatable): 'default' (the inverse's "
            "defaults) and/or 'previous' (the earlier equilibrium tolerance 1e-7 N and LM "
            "model-decrease tolerance 5e-3), for a before/after on the same machine state.",
        ),
    ] = None,
    output: Annotated[OutputFormat, typer.Option(help="table for people, json for programs.")] = (
        OutputFormat.table
    ),
    json_out: Annotated[Path | None, typer.Option(help="Also write the JSON to this file.")] = None,
) -> None:
    """Inverse per frame on a warm-started speech-like sequence: median/p90 seconds per
    frame, as a multiple of one factorization (goal ≤ 2.0), LM and Newton iterations
    (over all frames, and per warm frame), cold vs warm start, peak memory, per option
    set (--variant). Each size runs in its own process."""
    binary = str(find_executable("physeme-bench-invert"))
    variants = variant or ["default"]
    for v in variants:
        if v not in ("default", "previous"):
            raise typer.BadParameter(f"--variant is 'default' or 'previous', got {v!r}")
    common = ["--frames", str(frames), "--jacobian", jacobian, "--output", "json"]
    for v in variants:
        common += ["--variant", v]
    runs = (
        [["--bundle", str(bundle)]]
        if bundle
        else [["--tets", str(n)] for n in (tets or [30_000, 100_000])]
    )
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
