"""Benchmark of the model builder on the generated face: the resolution knob and its cost.

For each target tet count it generates the face's anatomy spec
(:func:`physeme.model.generate.generate_face`) and builds it with
``physeme-model build --tets N``, and records:

* ``target``, ``tets`` and ``ratio`` (tets / target): how well the knob holds;
* ``build_s``: wall-clock seconds of the builder process; ``tetgen_runs``;
* ``peak_mb``: the builder's peak resident memory (its own and that of the
  TetGen child processes it forks, from ``wait4``), MiB;
* ``min_dihedral_deg``, ``max_radius_edge_ratio`` and
  ``fraction_above_bound`` (tets whose radius-edge ratio exceeds the quality
  bound / tets), from ``physeme-model info``.

:func:`main` is a typer command (``physeme bench model``): it prints a table
and writes the rows as ``build.json`` into the output folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from physeme.errors import PhysemeError
from physeme.model.generate import generate_face
from physeme.settings import find_executable

DEFAULT_TARGETS = [10_000, 30_000, 100_000]


def _run_measured(command: list[str], log_dir: Path, name: str) -> tuple[str, float, float]:
    """Runs ``command``; returns (stdout, wall seconds, peak resident MiB).

    The output goes to files rather than pipes so the child can be reaped with
    ``os.wait4``, whose resource usage is that child's alone (with the
    grandchildren it waited for), not the running maximum over all children.
    """
    stdout_path, stderr_path = log_dir / f"{name}.out", log_dir / f"{name}.err"
    started = time.perf_counter()
    with stdout_path.open("wb") as stdout, stderr_path.open("wb") as stderr:
        process = subprocess.Popen(command, stdout=stdout, stderr=stderr)
        _, status, usage = os.wait4(process.pid, 0)
    seconds = time.perf_counter() - started
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        lines = stderr_path.read_text(errors="replace").strip().splitlines()
        raise PhysemeError(
            f"{' '.join(command[:2])} failed ({process.returncode}): "
            + (lines[-1] if lines else "no message")
        )
    return stdout_path.read_text(), seconds, usage.ru_maxrss / 1024.0  # Linux: KiB


def measure_builds(targets: list[int], out: Path, seed: int = 0) -> list[dict[str, Any]]:
    """Generates and builds the face at each target; one row per target (see module doc).

    Args:
        targets: tet counts to ask for, each ≥ 1000.
        out: folder for the specs, bundles and the builder's logs (``<target>/``).
        seed: marker-layout seed of the generated face.

    Raises:
        PhysemeError: a target below 1000, or the builder failing.
    """
    if not targets:
        raise PhysemeError("no targets given")
    if min(targets) < 1000:
        raise PhysemeError(f"targets must be ≥ 1000 tets, got {min(targets)}")
    binary = str(find_executable("physeme-model"))
    rows: list[dict[str, Any]] = []
    for target in targets:
        folder = out / str(target)
        folder.mkdir(parents=True, exist_ok=True)
        spec_dir, bundle_dir = folder / "spec", folder / "bundle"
        started = time.perf_counter()
        generate_face(spec_dir, target_tets=target, seed=seed)
        generate_s = time.perf_counter() - started
        stdout, build_s, peak_mb = _run_measured(
            [binary, "build", str(spec_dir), str(bundle_dir), "--tets", str(target),
             "--force", "--output", "json"],
            folder,
            "build",
        )
        build = json.loads(stdout)
        info_out, _, _ = _run_measured(
            [binary, "info", str(bundle_dir), "--output", "json"], folder, "info"
        )
        info = json.loads(info_out)
        tets = int(info["tets"])
        rows.append(
            {
                "target": target,
                "tets": tets,
                "ratio": tets / target,
                "generate_s": generate_s,
                "build_s": build_s,
                "peak_mb": peak_mb,
                "tetgen_runs": build["tetgen_runs"],
                "tetgen_switches": build["tetgen_switches"],
                "min_dihedral_deg": info["min_dihedral_deg"],
                "max_radius_edge_ratio": info["max_radius_edge_ratio"],
                "quality_bound": info["quality_bound"],
                "tets_above_bound": info["tets_above_quality_bound"],
                "fraction_above_bound": info["tets_above_quality_bound"] / tets,
                "note": build.get("note", ""),
            }
        )
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a fixed-width text table."""
    header = (
        f"{'target':>9} {'tets':>9} {'ratio':>6} {'build s':>8} {'peak MB':>8} {'runs':>4} "
        f"{'min dih°':>8} {'>bound':>7}"
    )
    lines = [header]
    for r in rows:
        lines.append(
            f"{r['target']:>9} {r['tets']:>9} {r['ratio']:>6.3f} {r['build_s']:>8.1f} "
            f"{r['peak_mb']:>8.0f} {r['tetgen_runs']:>4} {r['min_dihedral_deg']:>8.2f} "
            f"{100 * r['fraction_above_bound']:>6.2f}%"
        )
    return "\n".join(lines)


def main(
    tets: Annotated[
        list[int] | None,
        typer.Option(help="Target tet count; repeat for several (default 10k, 30k, 100k)."),
    ] = None,
    out: Annotated[
        Path, typer.Option(help="Folder for the specs, bundles, logs and build.json.")
    ] = Path("bench-build"),
    seed: Annotated[int, typer.Option(help="Seed of the generated face's marker layout.")] = 0,
) -> None:
    """Model builder on the generated face: tets vs target, build time, peak memory, quality."""
    targets = list(tets) if tets else list(DEFAULT_TARGETS)
    try:
        rows = measure_builds(targets, out, seed=seed)
    except PhysemeError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(1) from e
    print(format_table(rows))
    (out / "build.json").write_text(json.dumps(rows, indent=2))
    print(f"wrote {out / 'build.json'}")


if __name__ == "__main__":
    typer.run(main)
