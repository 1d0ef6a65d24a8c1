"""Phone codes, intervals and timelines: mapping, validation, normal form, JSON."""

from __future__ import annotations

import pytest
from physeme.align import (
    Label,
    LabelError,
    Phone,
    PhoneInterval,
    PhoneTimeline,
    UnknownPhoneError,
    to_phone,
)
from pydantic import ValidationError


@pytest.mark.parametrize(
    ("label", "phone"),
    [
        ("AH0", "ah"),
        ("AH", "ah"),
        ("ah", "ah"),
        ("ER1", "er"),
        ("IY2", "iy"),
        ("AX", "ah"),
        ("ax", "ah"),
        ("axr", "er"),
        ("ix", "ih"),
        ("dx", "d"),
        ("en", "n"),
        ("hv", "hh"),
        ("NG", "ng"),
        ("k-ae+t", "ae"),
        ("sil-k+ae", "k"),
        ("SIL", "pau"),
        ("sil", "pau"),
        ("<sil>", "pau"),
        ("<s>", "pau"),
        ("</s>", "pau"),
        ("h#", "pau"),
        ("brth", "pau"),
        ("pau", "pau"),
        ("sp", "pau"),
        ("", "pau"),
        ("  ", "pau"),
        ("+NSN+", "pau"),
        ("+SPN+", "pau"),
        ("[NOISE]", "pau"),
        ("NOISE", "pau"),
        ("silence", "pau"),
    ],
)
def test_to_phone_maps_cmu_festival_timit_and_pauses(label: str, phone: str) -> None:
    assert to_phone(label) == Phone(phone)


def test_phone_set_is_39_cmu_phones_and_pau() -> None:
    assert len(Phone) == 40
    assert all(
        p.value == p.value.lower() and not any(c.isdigit() for c in p.value)
        for p in Phone
    )
    assert [p for p in Phone if p.is_pause] == [Phone.PAU]
    assert "ax" not in {p.value for p in Phone}


@pytest.mark.parametrize("label", ["speech", "qq", "AH7", "a-b-c"])
def test_to_phone_rejects_unknown_labels_naming_them(label: str) -> None:
    with pytest.raises(UnknownPhoneError, match=repr(label)) as info:
        to_phone(label, "x.lab:3")
    assert info.value.label == label
    assert "x.lab:3" in str(info.value)


def _iv(phone: str, start: float, end: float) -> PhoneInterval:
    return PhoneInterval(phone=Phone(phone), start_s=start, end_s=end)


def test_interval_needs_positive_length_and_nonnegative_start() -> None:
    assert _iv("t", 0.1, 0.25).duration_s == pytest.approx(0.15)
    with pytest.raises(ValidationError, match="must be after"):
        _iv("t", 0.2, 0.2)
    with pytest.raises(ValidationError, match=">= 0"):
        _iv("t", -0.1, 0.2)
    with pytest.raises(ValidationError, match="finite"):
        _iv("t", 0.0, float("inf"))
    with pytest.raises(ValidationError):
        PhoneInterval.model_validate({"phone": "AH0", "start_s": 0, "end_s": 1})


def test_timeline_fills_gaps_with_pau_and_merges_adjacent_pauses() -> None:
    timeline = PhoneTimeline(
        (
            _iv("pau", 0.0, 0.1),
            _iv("pau", 0.1, 0.2),
            _iv("hh", 0.3, 0.35),
            _iv("iy", 0.35, 0.5),
            _iv("pau", 0.6, 0.7),
        )
    )
    assert [(i.phone.value, i.start_s, i.end_s) for i in timeline.intervals] == [
        ("pau", 0.0, 0.3),
        ("hh", 0.3, 0.35),
        ("iy", 0.35, 0.5),
        ("pau", 0.5, 0.7),
    ]
    assert timeline.phones == (Phone.PAU, Phone.HH, Phone.IY, Phone.PAU)
    assert (timeline.start_s, timeline.end_s, len(timeline)) == (0.0, 0.7, 4)
    assert timeline.duration_s == pytest.approx(0.7)
    assert timeline[1].phone is Phone.HH


def test_timeline_keeps_repeated_speech_phones() -> None:
    timeline = PhoneTimeline((_iv("t", 0.0, 0.1), _iv("t", 0.1, 0.2)))
    assert timeline.phones == (Phone.T, Phone.T)


def test_timeline_snaps_boundaries_within_tolerance() -> None:
    # 0.41 + 0.04 = 0.44999999999999996 in floating point, as pocketsphinx JSON gives.
    timeline = PhoneTimeline((_iv("w", 0.33, 0.41 + 0.04), _iv("ah", 0.45, 0.5)))
    assert len(timeline) == 2
    assert timeline[1].start_s == timeline[0].end_s


def test_timeline_rejects_overlap_disorder_and_emptiness() -> None:
    with pytest.raises(ValidationError, match="starts before"):
        PhoneTimeline((_iv("hh", 0.0, 0.2), _iv("iy", 0.1, 0.3)))
    with pytest.raises(ValidationError, match="starts before"):
        PhoneTimeline((_iv("iy", 0.5, 0.6), _iv("hh", 0.0, 0.2)))
    with pytest.raises(ValidationError, match="at least one"):
        PhoneTimeline(())


def test_from_labels_maps_labels_and_raises_label_errors() -> None:
    timeline = PhoneTimeline.from_labels(
        [Label("SIL", 0.0, 0.2), Label("HH", 0.2, 0.3), Label("IY0", 0.3, 0.4)],
        where="f",
    )
    assert timeline.phones == (Phone.PAU, Phone.HH, Phone.IY)
    with pytest.raises(LabelError, match=r"^f: .*starts before"):
        PhoneTimeline.from_labels(
            [Label("hh", 0.0, 0.3), Label("iy", 0.2, 0.4)], where="f"
        )
    with pytest.raises(LabelError, match=r"f: interval 2: .*must be after"):
        PhoneTimeline.from_labels(
            [Label("hh", 0.0, 0.3), Label("iy", 0.5, 0.5)], where="f"
        )
    with pytest.raises(UnknownPhoneError, match="f interval 1"):
        PhoneTimeline.from_labels([Label("speech", 0.0, 0.3)], where="f")
    with pytest.raises(LabelError, match="at least one"):
        PhoneTimeline.from_labels([], where="f")


def test_json_is_a_list_of_phone_start_end_and_round_trips() -> None:
    timeline = PhoneTimeline(
        (_iv("hh", 0.21, 0.27), _iv("iy", 0.27, 0.33), _iv("pau", 0.33, 1.0))
    )
    data = timeline.model_dump(mode="json")
    assert data == [
        {"phone": "hh", "start_s": 0.21, "end_s": 0.27},
        {"phone": "iy", "start_s": 0.27, "end_s": 0.33},
        {"phone": "pau", "start_s": 0.33, "end_s": 1.0},
    ]
    assert PhoneTimeline.model_validate_json(timeline.model_dump_json()) == timeline
    # Loading JSON normalizes it too.
    gappy = '[{"phone": "hh", "start_s": 0.1, "end_s": 0.2}, {"phone": "iy", "start_s": 0.3, "end_s": 0.4}]'
    assert PhoneTimeline.model_validate_json(gappy).phones == (
        Phone.HH,
        Phone.PAU,
        Phone.IY,
    )
    with pytest.raises(ValidationError):
        PhoneTimeline.model_validate_json(
            '[{"phone": "AH0", "start_s": 0, "end_s": 1}]'
        )


def test_timeline_is_immutable() -> None:
    interval = _iv("hh", 0.0, 0.1)
    with pytest.raises(ValidationError):
        interval.start_s = 0.05  # type: ignore[misc]
