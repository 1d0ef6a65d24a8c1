"""espeak events → phone timeline: boundaries are the events' samples; folds and splits."""

from __future__ import annotations

import pytest
from physeme.align.phones import Phone
from physeme.capture.speech import SpeechSynthesisError
from physeme.capture.speech.espeak import PhonemeEvent
from physeme.capture.speech.phonemes import (
    ESPEAK_TO_FESTIVAL,
    FOLDED_FRACTION,
    SPLIT_FRACTION,
    festival_phones,
    timeline_from_events,
)

RATE = 1000  # samples per second: sample numbers read as milliseconds


def _events(*pairs: tuple[str, int]) -> list[PhonemeEvent]:
    return [PhonemeEvent(name, sample, 1) for name, sample in pairs]


def _spans(timeline: object) -> list[tuple[str, float, float]]:
    return [
        (i.phone.value, round(i.start_s * RATE, 9), round(i.end_s * RATE, 9))
        for i in timeline.intervals  # type: ignore[attr-defined]
    ]


def test_boundaries_are_the_event_samples_shifted_by_the_lead() -> None:
    events = _events(("b", 40), ("i:", 100), ("m", 300), ("_:", 380), ("_", 390))
    timeline = timeline_from_events(
        events, 400, RATE, lead_samples=200, tail_samples=100
    )
    assert _spans(timeline) == [
        ("pau", 0, 240),  # the lead and espeak's own leading silence, merged
        ("b", 240, 300),
        ("iy", 300, 500),
        ("m", 500, 580),
        ("pau", 580, 700),  # espeak's end pauses and the tail, merged
    ]
    assert timeline.end_s == pytest.approx(0.7)


def test_zero_length_liquid_takes_the_end_of_its_vowel() -> None:
    # espeak's "pool": the l's event comes where the vowel's sequence ends.
    events = _events(("p", 0), ("u:", 50), ("l", 350), ("_:", 350), ("_", 360))
    spans = _spans(timeline_from_events(events, 370, RATE))
    cut = 350 - FOLDED_FRACTION * 300
    assert spans == [("p", 0, 50), ("uw", 50, cut), ("l", cut, 350), ("pau", 350, 370)]


def test_zero_length_phone_with_nothing_before_folds_forward() -> None:
    events = _events(("m", 0), ("A:", 0), ("_", 200))
    spans = _spans(timeline_from_events(events, 210, RATE))
    cut = FOLDED_FRACTION * 200
    assert spans == [("m", 0, cut), ("aa", cut, 200), ("pau", 200, 210)]


def test_several_zero_length_phones_share_the_fold() -> None:
    events = _events(("_", 0), ("m", 50), ("n", 50), ("A:", 50), ("_", 250))
    spans = _spans(timeline_from_events(events, 260, RATE))
    step = FOLDED_FRACTION * 200 / 2
    assert spans == [
        ("pau", 0, 50),
        ("m", 50, 50 + step),
        ("n", 50 + step, 50 + 2 * step),
        ("aa", 50 + 2 * step, 250),
        ("pau", 250, 260),
    ]
    with pytest.raises(SpeechSynthesisError, match="no audio to fold into"):
        timeline_from_events(_events(("i:", 0), ("_", 90), ("m", 100)), 100, RATE)


def test_two_phone_mnemonics_are_split() -> None:
    events = _events(("f", 0), ("A@", 100), ("_", 400))
    spans = _spans(timeline_from_events(events, 420, RATE))
    split = 100 + SPLIT_FRACTION * 300
    assert spans == [
        ("f", 0, 100),
        ("aa", 100, split),
        ("r", split, 400),
        ("pau", 400, 420),
    ]


def test_the_table_maps_to_phones_and_pauses() -> None:
    assert festival_phones("tS") == (Phone.CH,)
    assert festival_phones("_:") == festival_phones("_!") == (Phone.PAU,)
    assert festival_phones("@L") == (Phone.AH, Phone.L)
    assert all(1 <= len(v) <= 2 for v in ESPEAK_TO_FESTIVAL.values())
    covered = {p for phones in ESPEAK_TO_FESTIVAL.values() for p in phones}
    assert covered == set(Phone)  # every Festival phone is reachable
    with pytest.raises(SpeechSynthesisError, match="no Festival code"):
        festival_phones("Q!")


def test_bad_events_are_errors() -> None:
    with pytest.raises(SpeechSynthesisError, match="out of order"):
        timeline_from_events(_events(("b", 50), ("i:", 10)), 100, RATE)
    with pytest.raises(SpeechSynthesisError, match="out of order"):
        timeline_from_events(_events(("b", 150)), 100, RATE)
    with pytest.raises(SpeechSynthesisError, match="no speech"):
        timeline_from_events(_events(("_", 0)), 100, RATE)
