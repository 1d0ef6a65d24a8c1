"""espeak-ng through its library: deterministic audio and its own phoneme events."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from physeme.capture.speech import SpeechSynthesisError, synthesize
from physeme.capture.speech.corpus import EXTRA_WORDS
from physeme.capture.speech.phonemes import timeline_from_events

pytestmark = pytest.mark.usefixtures("espeak")


def test_same_arguments_give_the_same_audio_and_events() -> None:
    first = synthesize("cheese", rate_wpm=150, pitch=45)
    synthesize("moon")  # what came before must not matter
    second = synthesize("cheese", rate_wpm=150, pitch=45)
    assert np.array_equal(first.samples, second.samples)
    assert first.events == second.events
    assert first.rate_hz == 22050
    assert [e.name for e in first.events] == ["tS", "i:", "z", "_:", "_"]


def test_events_are_ordered_and_inside_the_audio() -> None:
    synthesis = synthesize("algorithm")
    samples = [e.sample for e in synthesis.events]
    assert samples == sorted(samples)
    assert 0 <= samples[0] and samples[-1] <= len(synthesis.samples)
    assert synthesis.events[-1].name.startswith("_")


def test_rate_changes_the_timing() -> None:
    slow, fast = synthesize("mother", rate_wpm=110), synthesize("mother", rate_wpm=200)
    assert len(slow.samples) > 1.3 * len(fast.samples)


def test_bad_requests_are_errors() -> None:
    with pytest.raises(SpeechSynthesisError, match="empty"):
        synthesize("  ")
    with pytest.raises(SpeechSynthesisError, match="rate_wpm"):
        synthesize("moon", rate_wpm=10)
    with pytest.raises(SpeechSynthesisError, match="pitch"):
        synthesize("moon", pitch=101)
    with pytest.raises(SpeechSynthesisError, match="voice"):
        synthesize("moon", voice="no-such-voice")


def test_espeak_says_the_full_corpus_words_as_listed() -> None:
    """The demo words are checked on the generated takes; here the full corpus's extra."""

    def phones(text: str) -> tuple[str, ...]:
        s = synthesize(text)
        timeline = timeline_from_events(s.events, len(s.samples), s.rate_hz)
        return tuple(p.value for p in timeline.phones if not p.is_pause)

    with ThreadPoolExecutor(max_workers=2) as pool:
        said = list(pool.map(phones, [w.text for w in EXTRA_WORDS]))
    wrong = {
        w.text: (" ".join(p.value for p in w.phones), " ".join(s))
        for w, s in zip(EXTRA_WORDS, said, strict=True)
        if tuple(p.value for p in w.phones) != s
    }
    assert not wrong
