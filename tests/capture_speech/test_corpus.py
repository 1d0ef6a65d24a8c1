"""The corpus: every phone in several contexts, held-out words apart, deterministic."""

from __future__ import annotations

import pytest
from physeme.align.phones import Phone
from physeme.capture.speech.corpus import (
    DEMO_WORDS,
    EXTRA_WORDS,
    HELDOUT_WORDS,
    Position,
    VowelContext,
    phone_contexts,
    speech_corpus,
)

MIN_DEMO_OCCURRENCES = 4
MIN_FULL_OCCURRENCES = 12


def test_demo_corpus_covers_every_phone_in_two_words_or_more() -> None:
    corpus = speech_corpus("demo")
    counts = corpus.phone_counts()
    assert set(counts) == set(Phone)  # 39 phones + pau
    assert len(counts) == 40
    assert min(counts.values()) >= MIN_DEMO_OCCURRENCES, {
        p.value: n for p, n in counts.items() if n < MIN_DEMO_OCCURRENCES
    }
    contexts = corpus.context_counts()
    assert all(contexts[p]["words"] >= 2 for p in Phone if not p.is_pause)
    assert counts[Phone.PAU] == 2 * len(corpus.corpus_takes)


def test_demo_size_fits_the_demo() -> None:
    corpus = speech_corpus("demo")
    assert len(corpus.words) == len(DEMO_WORDS) == 38
    assert len(corpus.corpus_takes) == 76
    assert len(corpus.heldout_takes) == len(HELDOUT_WORDS)


def test_full_corpus_is_larger_and_covers_every_phone_more() -> None:
    demo, full = speech_corpus("demo"), speech_corpus("full")
    assert len(full.words) == len(DEMO_WORDS) + len(EXTRA_WORDS)
    assert set(demo.words) <= set(full.words)
    assert full.repetitions == 3
    assert min(full.phone_counts().values()) >= MIN_FULL_OCCURRENCES


def test_words_are_unique_and_phones_are_speech() -> None:
    words = DEMO_WORDS + EXTRA_WORDS
    assert len({w.text for w in words}) == len(words)
    assert all(w.phones and not any(p.is_pause for p in w.phones) for w in words)


@pytest.mark.parametrize("size", ["demo", "full"])
def test_heldout_words_are_in_no_corpus(size: str) -> None:
    corpus = speech_corpus(size)  # type: ignore[arg-type]
    texts = {w.text for w in corpus.words}
    assert not texts & set(HELDOUT_WORDS)
    assert [t.word.text for t in corpus.heldout_takes] == list(HELDOUT_WORDS)
    with pytest.raises(ValueError, match="held-out"):
        speech_corpus(size, heldout=("moon",))  # type: ignore[arg-type]


def test_bilabials_rounded_and_spread_contexts_are_all_present() -> None:
    counts = speech_corpus("demo").context_counts()
    for phone in (Phone.P, Phone.B, Phone.M, Phone.F, Phone.SH, Phone.S, Phone.T):
        assert (
            counts[phone].get("next to rounded", 0) > 0
            or counts[phone].get("next to open", 0) > 0
        ), phone
        assert counts[phone].get("next to spread", 0) > 0 or phone in (Phone.F,), phone
    for phone in (Phone.P, Phone.M, Phone.T, Phone.S, Phone.D):
        assert counts[phone].get("initial", 0) > 0, phone
        assert counts[phone].get("final", 0) > 0, phone


def test_phone_contexts() -> None:
    (word,) = [w for w in DEMO_WORDS if w.text == "moon"]
    assert phone_contexts(word) == [
        (Phone.M, Position.INITIAL, VowelContext.ROUNDED),
        (Phone.UW, Position.MEDIAL, VowelContext.NONE),
        (Phone.N, Position.FINAL, VowelContext.ROUNDED),
    ]


def test_takes_are_deterministic_unique_and_in_recording_order() -> None:
    first, second = (
        speech_corpus("demo", repetitions=3),
        speech_corpus("demo", repetitions=3),
    )
    assert first == second
    names = [t.name for t in first.takes]
    assert len(set(names)) == len(names)
    assert [t.repetition for t in first.corpus_takes] == [
        r for r in range(3) for _ in DEMO_WORDS
    ]
    assert names[0] == "000_peep_r0"
    with pytest.raises(ValueError, match="repetitions"):
        speech_corpus("demo", repetitions=0)
    with pytest.raises(ValueError, match="size"):
        speech_corpus("huge")  # type: ignore[arg-type]
