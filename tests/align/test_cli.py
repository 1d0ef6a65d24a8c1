"""``physeme align``: JSON and table output, TextGrid export, raw input, errors.

The root app is built here the way ``physeme.cli.main`` adds the command
(``app.add_typer(align.app)``), so the test does not depend on main.py's wiring.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import typer
from physeme.align import AlignmentError, OutOfVocabularyError, read_textgrid
from physeme.cli import align as align_cli
from typer.testing import CliRunner

GOFORWARD = "go forward ten meters"
PHONE_CODES = "pau g ow f ao r w er d t eh n m iy t er z pau"
PHONES = PHONE_CODES.split()


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    root = typer.Typer(pretty_exceptions_enable=False, add_completion=False)
    root.add_typer(align_cli.app)

    @root.callback()
    def _root() -> None:
        """Test root."""

    return root


def test_json_output_and_textgrid(
    app: typer.Typer, goforward_raw: Path, tmp_path: Path
) -> None:
    grid = tmp_path / "out.TextGrid"
    result = CliRunner().invoke(
        app,
        [
            "align",
            str(goforward_raw),
            "--rate",
            "16000",
            "--text",
            GOFORWARD,
            "--output",
            "json",
            "--textgrid",
            str(grid),
        ],
    )
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [row["phone"] for row in rows] == PHONES
    assert set(rows[0]) == {"phone", "start_s", "end_s"}
    assert rows[0]["start_s"] == 0.0 and all(
        a["end_s"] == b["start_s"] for a, b in itertools.pairwise(rows)
    )
    assert [p.value for p in read_textgrid(grid).phones] == PHONES


def test_table_output_for_wav(app: typer.Typer, shared_data: Path) -> None:
    wav = (
        shared_data
        / "speech"
        / "librivox"
        / "sense_and_sensibility_01_austen_64kb-0930.wav"
    )
    text = wav.with_suffix(".txt").read_text()
    result = CliRunner().invoke(app, ["align", str(wav), "-t", text])
    assert result.exit_code == 0, result.output
    assert "phone" in result.stdout and "start (s)" in result.stdout
    assert "pauses over 3.29 s" in result.stdout


def test_pronounce_option(app: typer.Typer, goforward_raw: Path) -> None:
    args = [
        "align",
        str(goforward_raw),
        "--rate",
        "16000",
        "--text",
        "go forwardz ten meters",
        "--output",
        "json",
    ]
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, OutOfVocabularyError)
    assert "'forwardz'" in str(result.exception)
    result = CliRunner().invoke(app, [*args, "--pronounce", "forwardz=F AO R W ER D Z"])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(app, [*args, "--pronounce", "forwardz"])
    assert isinstance(result.exception, AlignmentError)
    assert "WORD=PHONES" in str(result.exception)


def _unboxed(text: str) -> str:
    """Usage errors come in a rich box wrapped to the terminal's width: flatten it."""
    return " ".join(text.replace("│", " ").split())


def test_user_errors(app: typer.Typer, goforward_raw: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["align", str(goforward_raw), "--text", GOFORWARD])
    assert isinstance(result.exception, AlignmentError)
    assert "--rate" in str(result.exception)
    result = CliRunner().invoke(
        app, ["align", str(tmp_path / "absent.wav"), "--text", "x"]
    )
    assert result.exit_code == 2 and "does not exist" in _unboxed(result.output)
    result = CliRunner().invoke(app, ["align", str(goforward_raw), "--rate", "16000"])
    assert result.exit_code == 2 and "--text" in _unboxed(result.output)
