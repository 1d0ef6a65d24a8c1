"""The main job end to end, small: the demo's stages on a two-word corpus at 30 Hz.

Every stage is the real one `make demo` runs — the generated face built by
``physeme-model``, a generated capture (espeak-ng audio, forward simulation, C3D), the
inverse as a job on the local executor through the store, the physeme rebuild, the
synthesis of a word that is not in the corpus from its own audio (aligned by
pocketsphinx), and the comparison with that word's ground truth — only smaller: two
corpus words, 30 Hz, one model for capture and inverse.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from physeme.cli.demo import plan_corpus, run_demo


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("demo")
    plan = plan_corpus(out, "bye", 30.0, tets=20_000, truth_tets=None)
    assert set(plan.word_phones) == {"b", "ay"}
    results = run_demo(out, plan)
    return {r.name.split(" ")[0]: r.figures for r in results}


def test_every_stage_ran_and_the_job_solved_every_frame(
    demo_run: dict[str, dict],
) -> None:
    figures = demo_run
    inverse = figures["invert"]
    assert inverse["frames"] > 0 and inverse["failed"] == 0
    assert inverse["marker_rms_mm"] < 1.0  # the capture's noise is 0.4 mm per axis
    assert inverse["activation_rms_error"] < 0.1
    assert figures["rebuild"]["version"] == 1 and figures["rebuild"]["physemes"] > 0


def test_the_synthesized_word_is_close_to_its_truth(
    demo_run: dict[str, dict],
) -> None:
    figures = demo_run
    synth = figures["synthesize"]
    assert synth["word"] == "bye"
    # Better than not moving at all, by a margin.
    assert synth["marker_rms_mm"] < 0.7 * synth["truth_motion_rms_mm"], synth
    comparison = json.loads((Path(synth["outputs"]) / "comparison.json").read_text())
    (bilabial,) = comparison["bilabials"]
    assert bilabial["phone"] == "b"
    assert bilabial["synth_min_gap_mm"] < bilabial["rest_gap_mm"]  # the lips close in
    report = json.loads((Path(synth["outputs"]) / "report.json").read_text())
    # Contact is on by default in synthesis; every frame of the word converges
    # (a frame that does not is reported in report.json, not hidden).
    assert report["simulation"]["converged_frames"] == report["frames"], report["simulation"]
    for name in ("activations.png", "contact_sheet.png", "sequence.usda"):
        assert (Path(synth["outputs"]) / name).is_file()
