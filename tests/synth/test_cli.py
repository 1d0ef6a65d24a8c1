"""``physeme synth`` from the command line: a store with a physeme set, a phones file."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

from physeme.align import write_timeline_json
from physeme.cli.main import app
from physeme.errors import PhysemeError
from physeme.physemes import write_take_npz
from typer.testing import CliRunner

_spec = importlib.util.spec_from_file_location(
    "synth_helpers", Path(__file__).with_name("helpers.py")
)
assert _spec is not None and _spec.loader is not None
helpers = sys.modules.get("synth_helpers") or importlib.util.module_from_spec(_spec)
if "synth_helpers" not in sys.modules:
    sys.modules["synth_helpers"] = helpers
    _spec.loader.exec_module(helpers)
TARGET = helpers.TARGET


def _run(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


def _store_with_a_set(folder: Path) -> str:
    source = folder / "takes"
    source.mkdir()
    for signals, timeline in helpers.library_takes():
        write_take_npz(source / f"{signals.take}.npz", signals)
        write_timeline_json(source / f"{signals.take}.json", timeline)
    url = f"sqlite:///{folder / 'store.db'}"
    result = _run("physemes", "rebuild", "--source", str(source), "--store-url", url)
    assert result.exit_code == 0, result.stdout
    return url


def test_synth_from_the_store(tiny_model: Any, tmp_path: Path) -> None:
    url = _store_with_a_set(tmp_path)
    phones = tmp_path / "pam.json"
    write_timeline_json(phones, TARGET)
    out = tmp_path / "out"
    result = _run(
        "synth", "--phones", str(phones), "--model", str(tiny_model.path), "--store-url", url,
        "--out", str(out), "--expression", str(_expression(tmp_path)), "--exr-size", "32",
        "--output", "json",
    )  # fmt: skip
    assert result.exit_code == 0, (result.stdout, result.exception)
    report = json.loads(result.stdout)
    assert report["physeme_set"]["version"] == 1
    assert report["simulation"]["converged_frames"] == report["frames"]
    assert (out / "report.json").is_file() and (out / "contact_sheet.png").is_file()
    signal = __import__("numpy").load(out / "signal.npz")
    # The expression holds depressor_r at ≥ 0.3 throughout (added, then clamped).
    assert signal["activations"][:, 1].min() >= 0.3 - 1e-9


def _expression(folder: Path) -> Path:
    path = folder / "expression.json"
    path.write_text(json.dumps({"activations": {"depressor_r": 0.3}}))
    return path


def test_synth_without_a_store_set_says_what_to_do(
    tiny_model: Any, tmp_path: Path
) -> None:
    phones = tmp_path / "pam.json"
    write_timeline_json(phones, TARGET)
    result = _run(
        "synth", "--phones", str(phones), "--model", str(tiny_model.path),
        "--store-url", f"sqlite:///{tmp_path / 'empty.db'}",
    )  # fmt: skip
    assert result.exit_code != 0
    assert "physemes rebuild" in (result.stdout + str(result.exception))


def test_synth_needs_audio_and_text_or_phones() -> None:
    result = _run("synth", "--text", "hello")
    assert result.exit_code != 0


def test_synth_refuses_bad_expressions_clearly(tiny_model: Any, tmp_path: Path) -> None:
    phones = tmp_path / "pam.json"
    write_timeline_json(phones, TARGET)
    batch = tmp_path / "batch.json"
    batch.write_text(json.dumps({"fits": [{"activations": {}}, {"activations": {}}]}))
    words = tmp_path / "words.json"
    words.write_text(json.dumps({"activations": {"depressor_r": "high"}}))
    url = _store_with_a_set(tmp_path)
    for expression, message in [
        ("grin", "unknown expression 'grin'"),
        (str(batch), "holds 2 fits"),
        (str(words), "expected a JSON object"),
        ('{"depressor": 0.2}', "unknown expression"),  # not a file: a preset's name
    ]:
        result = _run(
            "synth", "--phones", str(phones), "--model", str(tiny_model.path),
            "--store-url", url, "--expression", expression, "--out", str(tmp_path / "out"),
        )  # fmt: skip
        assert isinstance(result.exception, PhysemeError), result.exception
        assert message in str(result.exception)
        assert not (tmp_path / "out").exists()  # refused before any work
