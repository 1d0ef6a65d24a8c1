"""The physeme command as a user runs it (a real subprocess, the installed entry point)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import physeme

PHYSEME = Path(sys.executable).parent / "physeme"


def run(
    *args: str, check: bool = True, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``physeme ARGS``; ``env``: variables set on top of this process's environment."""
    return subprocess.run(
        [str(PHYSEME), *args],
        capture_output=True,
        text=True,
        check=check,
        timeout=60,
        env={**os.environ, **(env or {})},
    )


def test_help_explains_what_physeme_does() -> None:
    out = run("--help").stdout
    assert "physics-based speech animation" in out
    assert "worker" in out


def test_help_paragraphs_reflow_to_the_terminal() -> None:
    # At 80 columns the docstrings' own line breaks must not survive: each line of a
    # paragraph is filled to the width, only its last may be short.
    result = run("model", "response", "--help", env={"COLUMNS": "80"})
    description = result.stdout.split("Usage:")[1].split("╭")[0].splitlines()[2:]
    for line, following in itertools.pairwise(description):
        if line.strip() and following.strip():
            assert len(line.rstrip()) > 60, result.stdout
    # Placeholders in angle brackets stay (the help is markdown: they are code spans).
    assert "ict_<vertex" in run("model", "import-ict", "--help").stdout


def test_version() -> None:
    out = run("--version").stdout
    assert out.strip() == f"physeme {physeme.__version__}"
    assert physeme.__version__[0].isdigit()


def test_worker_ping_prints_versions_and_times() -> None:
    out = run("worker", "ping", "--count", "4").stdout
    assert "physeme-worker" in out
    assert "ceres" in out and "cholmod" in out
    assert "4 ping(s)" in out


def test_worker_ping_json_is_machine_readable() -> None:
    result = json.loads(run("worker", "ping", "--output", "json").stdout)
    assert result["schema_version"] == 1
    assert result["pings"] == 3
    assert result["exit_status"] == 0
    assert result["round_trip_ms"]["min"] <= result["round_trip_ms"]["max"]
    assert "pcl" in result["libraries"]


def test_user_error_is_one_line_and_nonzero_exit(tmp_path: Path) -> None:
    # A path long enough that a terminal-width wrap would break the line.
    missing = tmp_path / ("a-long-directory-name-" * 6) / "missing"
    result = run("worker", "ping", "--binary", str(missing), check=False)
    assert result.returncode == 1
    assert "physeme-worker not found" in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert str(missing) in result.stderr


def test_bad_option_is_a_usage_error() -> None:
    result = run("worker", "ping", "--count", "0", check=False)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr


def test_bench_invert_builds_the_face_once_and_reports_a_row(tmp_path: Path) -> None:
    # A small face and 3 frames: the command's plumbing (generate, build, reuse, measure),
    # not the figures.
    args = ["bench", "invert", "--face", "4000", "--frames", "3", f"--work={tmp_path}"]
    first = subprocess.run(
        [str(PHYSEME), *args, "--output", "json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    (row,) = json.loads(first.stdout)["rows"]
    assert row["model"] == "bundle" and row["muscles"] == 39
    assert 2000 < row["tets"] < 8000
    assert row["frames"] == 3 and row["converged"] == 3
    assert row["frame_over_factor"] > 0 and row["marker_rms_mm"] < 2.0
    manifest = tmp_path / "face-4000" / "bundle" / "manifest.json"
    built = manifest.stat().st_mtime_ns
    # Again, as a table: the face is reused, and every column is printed in full.
    second = subprocess.run(
        [str(PHYSEME), *args], capture_output=True, text=True, check=True, timeout=600
    )
    assert manifest.stat().st_mtime_ns == built
    assert "frame_over_factor" in second.stdout and "marker_rms_mm" in second.stdout
