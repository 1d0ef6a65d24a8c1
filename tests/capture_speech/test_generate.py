"""generate_speech_takes: files, timings equal to the TTS's own, lengths, determinism."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import soundfile  # type: ignore[import-untyped]
from physeme.align import align, boundary_agreement, read_textgrid, read_timeline
from physeme.capture import read_audio, read_transcript
from physeme.capture.speech import (
    HELDOUT_WORDS,
    SpeechTake,
    generate_speech_takes,
    load_speech_takes,
    read_manifest,
    speech_corpus,
    synthesize,
)
from physeme.capture.speech.generate import LEAD_SILENCE_S, TAIL_SILENCE_S
from physeme.capture.speech.phonemes import festival_phones, timeline_from_events
from physeme.capture.speech.targets import muscle_names

MAX_DEMO_AUDIO_S = 90.0


def _by_name(takes: list[SpeechTake]) -> dict[str, SpeechTake]:
    return {take.name: take for take in takes}


def _find(takes: list[SpeechTake], word: str, repetition: int = 0) -> SpeechTake:
    (take,) = [t for t in takes if t.transcript == word and t.repetition == repetition]
    return take


def test_every_take_has_its_files(demo_dir: Path, demo_takes: list[SpeechTake]) -> None:
    corpus = speech_corpus("demo")
    assert [t.name for t in demo_takes] == [t.name for t in corpus.takes]
    for take in demo_takes:
        assert take.audio_path.parent == demo_dir / take.split
        track = read_audio(take.audio_path)
        assert (track.sample_rate_hz, track.channels) == (22050, 1)
        assert read_transcript(take.transcript_path) == take.transcript
        assert read_textgrid(take.textgrid_path) == take.timeline
        assert read_timeline(take.timeline_path) == take.timeline
    assert (demo_dir / "preview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_audio_length_is_the_timeline_end_and_frames_cover_it(
    demo_takes: list[SpeechTake],
) -> None:
    for take in demo_takes:
        samples = read_audio(take.audio_path).samples
        assert samples == take.audio_samples
        assert take.timeline.start_s == 0.0
        assert take.timeline.end_s == pytest.approx(
            samples / take.audio_rate_hz, abs=1e-12
        )
        assert take.n_frames == math.ceil(take.timeline.end_s * 120 - 1e-9)
        assert take.times_s()[-1] < take.timeline.end_s
        assert take.activations.shape == (take.n_frames, 39)
        assert take.jaw.shape == (take.n_frames, 3)
        assert take.muscle_names == muscle_names()
        assert take.timeline.phones[0].is_pause and take.timeline.phones[-1].is_pause


def test_timings_are_the_tts_own_events(demo_takes: list[SpeechTake]) -> None:
    """Re-synthesize takes with their recorded rate and pitch: the audio is the file's,
    and every boundary of the timeline is an event's sample (or a documented fold/split
    point inside one event's span)."""
    exact = 0
    for take in demo_takes[::9]:
        synthesis = synthesize(
            take.transcript, rate_wpm=take.rate_wpm, pitch=take.pitch
        )
        rate = synthesis.rate_hz
        lead, tail = round(LEAD_SILENCE_S * rate), round(TAIL_SILENCE_S * rate)
        audio, _ = soundfile.read(str(take.audio_path), dtype="int16")
        assert np.array_equal(
            audio[lead : lead + len(synthesis.samples)], synthesis.samples
        )
        assert (
            not audio[:lead].any() and not audio[lead + len(synthesis.samples) :].any()
        )
        rebuilt = timeline_from_events(
            synthesis.events,
            len(synthesis.samples),
            rate,
            lead_samples=lead,
            tail_samples=tail,
        )
        assert rebuilt == take.timeline
        event_times = {(lead + e.sample) / rate for e in synthesis.events}
        speech = [
            e for e in synthesis.events if not festival_phones(e.name)[0].is_pause
        ]
        first_speech = (lead + speech[0].sample) / rate
        assert take.timeline[1].start_s == pytest.approx(first_speech, abs=1e-12)
        simple = all(len(festival_phones(e.name)) == 1 for e in synthesis.events)
        zero_length = any(
            a.sample == b.sample and not festival_phones(a.name)[0].is_pause
            for a, b in zip(synthesis.events, synthesis.events[1:], strict=False)
        )
        if simple and not zero_length:
            for interval in take.timeline.intervals[1:]:
                assert any(abs(interval.start_s - t) < 1e-12 for t in event_times), (
                    take.name
                )
            exact += 1
    assert exact >= 5


def test_timelines_match_the_expected_pronunciations(
    demo_takes: list[SpeechTake],
) -> None:
    words = {t.name: t.word for t in speech_corpus("demo").takes}
    for take in demo_takes:
        expected = words[take.name].phones
        if take.split == "corpus":
            said = tuple(p for p in take.timeline.phones if not p.is_pause)
            assert said == expected, take.name


def test_the_aligner_hears_the_same_phones(demo_takes: list[SpeechTake]) -> None:
    """pocketsphinx on the generated audio: the same phones, boundaries close."""
    for word in ("mother", "window", "garden"):
        take = _find(demo_takes, word)
        aligned = align(take.audio_path, take.transcript)
        assert aligned.phones == take.timeline.phones
        assert boundary_agreement(aligned, take.timeline).mean_abs_error_s < 0.05


def test_heldout_takes_have_audio_timings_and_signals(
    demo_takes: list[SpeechTake],
) -> None:
    heldout = [t for t in demo_takes if t.split == "heldout"]
    assert [t.transcript for t in heldout] == list(HELDOUT_WORDS)
    corpus_words = {t.transcript for t in demo_takes if t.split == "corpus"}
    assert not corpus_words & set(HELDOUT_WORDS)
    for take in heldout:
        assert len(take.timeline) >= 5 and take.activations.max() > 0.2


def test_repetitions_differ(demo_takes: list[SpeechTake]) -> None:
    first, second = _find(demo_takes, "moon", 0), _find(demo_takes, "moon", 1)
    assert (first.rate_wpm, first.pitch) != (second.rate_wpm, second.pitch)
    assert first.timeline.phones == second.timeline.phones
    assert first.n_frames != second.n_frames or not np.array_equal(
        first.activations, second.activations
    )


def test_manifest(demo_dir: Path, demo_takes: list[SpeechTake]) -> None:
    manifest = read_manifest(demo_dir)
    totals = manifest["totals"]
    assert totals["takes"] == 76 and totals["heldout_takes"] == 10
    assert totals["audio_s"] <= MAX_DEMO_AUDIO_S
    corpus_takes = [t for t in demo_takes if t.split == "corpus"]
    assert totals["frames"] == sum(t.n_frames for t in corpus_takes)
    assert min(manifest["phone_counts"].values()) >= 4
    assert len(manifest["phone_counts"]) == 40
    assert manifest["muscle_names"] == list(muscle_names())
    assert manifest["timings_s"]["total_wall"] > 0
    with np.load(demo_takes[0].signals_path) as data:
        assert float(data["rate_hz"]) == 120.0
        assert list(data["jaw_channels"]) == [
            "jaw_opening_deg",
            "jaw_slide_left_mm",
            "jaw_slide_right_mm",
        ]
        assert np.array_equal(data["times_s"], demo_takes[0].times_s())
    (demo_dir / "not_a_capture").mkdir(exist_ok=True)
    (demo_dir / "not_a_capture" / "manifest.json").write_text(
        json.dumps({"format": "x"})
    )
    from physeme.capture.speech import SpeechSynthesisError

    with pytest.raises(SpeechSynthesisError, match="not a speech-capture manifest"):
        read_manifest(demo_dir / "not_a_capture")


def test_generation_is_deterministic_for_a_seed(
    demo_takes: list[SpeechTake], tmp_path: Path
) -> None:
    """A second run (one repetition, no held-out words) remakes the first repetition's
    takes identically; another seed gives other signals."""
    again = generate_speech_takes(
        tmp_path / "again",
        "demo",
        seed=0,
        repetitions=1,
        include_heldout=False,
        plot=False,
    )
    first = _by_name(demo_takes)
    for take in again:
        before = first[take.name]
        assert take.audio_path.read_bytes() == before.audio_path.read_bytes()
        assert take.textgrid_path.read_bytes() == before.textgrid_path.read_bytes()
        assert take.timeline_path.read_bytes() == before.timeline_path.read_bytes()
        assert np.array_equal(take.activations, before.activations)
        assert np.array_equal(take.jaw, before.jaw)
    other = load_speech_takes(tmp_path / "again")
    assert [t.name for t in other] == [t.name for t in again]
    reseeded = generate_speech_takes(
        tmp_path / "other",
        "demo",
        seed=1,
        repetitions=1,
        include_heldout=False,
        plot=False,
    )
    assert any(
        a.n_frames != b.n_frames or not np.array_equal(a.activations, b.activations)
        for a, b in zip(again, reseeded, strict=True)
    )
