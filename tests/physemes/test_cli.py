"""``physeme physemes rebuild|list|show`` on a folder of takes and a SQLite store."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest
from physeme.align import write_timeline_json
from physeme.cli import physemes as cli
from physeme.cli.main import app
from physeme.physemes import (
    ExtractOptions,
    PhysemeInputError,
    RebuildOptions,
    write_take_npz,
)
from physeme.physemes.synthetic import synthetic_take
from physeme.store.physemes import SetValidation
from typer.testing import CliRunner

WORDS = {
    "cheese": [("pau", 0.1), ("ch", 0.1), ("iy", 0.2), ("z", 0.12), ("pau", 0.1)],
    "grind": [("g", 0.08), ("r", 0.08), ("ay", 0.2), ("n", 0.08), ("d", 0.06)],
}


@pytest.fixture
def source(tmp_path: Path) -> Path:
    folder = tmp_path / "takes"
    folder.mkdir()
    for word, phones in WORDS.items():
        take, timeline = synthetic_take(word, phones, muscles=5)
        write_take_npz(folder / f"{word}.npz", take)
        write_timeline_json(folder / f"{word}.json", timeline)
    return folder


def _run(*args: str) -> tuple[int, str, BaseException | None]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.stdout, result.exception


def test_rebuild_list_show_and_up_to_date(source: Path, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.db'}"
    code, out, _ = _run(
        "physemes", "rebuild", "--source", str(source), "--store-url", url
    )
    assert code == 0, out
    assert "switched: new version 1 is current (10 physemes" in out
    assert "missing phone(s)" in out
    code, out, _ = _run(
        "physemes",
        "rebuild",
        "--source",
        str(source),
        "--store-url",
        url,
        "--output",
        "json",
    )
    outcome = json.loads(out)
    assert code == 0 and outcome["status"] == "up_to_date" and outcome["version"] == 1
    code, out, _ = _run("physemes", "list", "--store-url", url, "--output", "json")
    sets = json.loads(out)
    assert [(s["version"], s["state"], s["records"]) for s in sets] == [
        (1, "current", 10)
    ]
    assert sets[0]["source"].startswith("directory ")
    assert (
        sets[0]["mean_quality"] == pytest.approx(1 / 1.5)
        and "zh" in sets[0]["missing_phones"]
    )
    code, out, _ = _run("physemes", "show", "--store-url", url, "--output", "json")
    shown = json.loads(out)
    stats = {p["label"]: p for p in shown["phones_detail"]}
    assert stats["pau"]["count"] == 2 and stats["iy"][
        "mean_duration_s"
    ] == pytest.approx(0.2)
    assert shown["report"]["ok"]
    code, out, _ = _run("physemes", "show", "1", "--store-url", url)
    assert code == 0 and "version 1 (current)" in out and "iy" in out
    code, out, _ = _run("physemes", "list", "--store-url", url)
    assert code == 0 and "current" in out


def test_a_failed_rebuild_exits_1_and_keeps_the_current_set(
    source: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'store.db'}"
    assert (
        _run("physemes", "rebuild", "--source", str(source), "--store-url", url)[0] == 0
    )
    code, out, _ = _run(
        "physemes",
        "rebuild",
        "--source",
        str(source),
        "--store-url",
        url,
        "--require-all-phones",
        "--output",
        "json",
    )
    outcome = json.loads(out)
    assert code == 1 and outcome["status"] == "failed" and outcome["version"] == 2
    assert "required phone(s) missing" in outcome["report"]["problems"][0]
    sets = json.loads(
        _run("physemes", "list", "--store-url", url, "--output", "json")[1]
    )
    assert [(s["version"], s["state"]) for s in sets] == [(2, "failed"), (1, "current")]


def test_user_errors(source: Path, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.db'}"
    # Neither --source nor --labels: the store's completed jobs, of which there are none.
    _, _, error = _run("physemes", "rebuild", "--store-url", url)
    assert error is not None and "no completed jobs" in str(error)
    code, _, _ = _run(
        "physemes", "rebuild", "--source", str(source), "--labels", str(source),
        "--store-url", url,
    )  # fmt: skip
    assert code == 2  # both
    empty = tmp_path / "empty"
    empty.mkdir()
    _, _, error = _run(
        "physemes", "rebuild", "--source", str(empty), "--store-url", url
    )
    assert isinstance(error, PhysemeInputError) and "no takes" in str(error)
    (source / "grind.json").unlink()
    _, _, error = _run(
        "physemes", "rebuild", "--source", str(source), "--store-url", url
    )
    assert isinstance(error, PhysemeInputError) and "no phone labels" in str(error)
    _, _, error = _run("physemes", "show", "--store-url", url)
    assert error is not None and "no current physeme set" in str(error)


def test_cli_defaults_are_the_library_defaults() -> None:
    defaults = {
        name: p.default
        for name, p in inspect.signature(cli.rebuild_command).parameters.items()
    }
    extract, validation = ExtractOptions(), SetValidation()
    assert defaults["max_lead_s"] == extract.max_lead_s
    assert defaults["residual_reference_mm"] == extract.residual_reference_mm
    assert defaults["max_residual_mm"] == validation.max_residual_rms_mm
    assert defaults["max_failed_fraction"] == validation.max_failed_fraction
    assert defaults["max_out_of_bounds"] == validation.max_out_of_bounds_fraction
    assert defaults["require_all_phones"] == validation.require_all_phones
    assert defaults["allow_coverage_loss"] == validation.allow_coverage_loss
    assert defaults["keep"] == RebuildOptions().keep
