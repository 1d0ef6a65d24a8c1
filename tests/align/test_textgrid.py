"""Praat TextGrid import/export: long and short formats, encodings, tiers, manual correction."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from physeme.align import (
    LabelError,
    Phone,
    PhoneInterval,
    PhoneTimeline,
    UnknownPhoneError,
    format_textgrid,
    read_pocketsphinx_json,
    read_textgrid,
    read_textgrid_labels,
    write_textgrid,
)
from pocketsphinx.to_textgrid import json_to_textgrid

LONG = """File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.5
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 1.5
        intervals: size = 2
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 1.5
            text = "he said ""hi"" [1]"
    item [2]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 1.5
        intervals: size = 4
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 0.35
            text = "HH"
        intervals [3]:
            xmin = 0.35
            xmax = 0.6
            text = "IY1"
        intervals [4]:
            xmin = 0.6
            xmax = 1.5
            text = "sil"
"""

SHORT = """File type = "ooTextFile"
Object class = "TextGrid"

0
1.5
<exists>
2
"TextTier"
"events"
0
1.5
1
0.7
"click"
"IntervalTier"
"segments"
0
1.5
3
0
0.2
""
0.2
0.9
"ax"
0.9
1.5
"m"
"""

CLIPS = ("0870", "0880", "0890", "0920", "0930")

EXPECTED_LONG = [
    ("pau", 0.0, 0.2),
    ("hh", 0.2, 0.35),
    ("iy", 0.35, 0.6),
    ("pau", 0.6, 1.5),
]


def _rows(timeline: PhoneTimeline) -> list[tuple[str, float, float]]:
    return [(i.phone.value, i.start_s, i.end_s) for i in timeline.intervals]


def test_reads_long_format_phone_tier_by_name(tmp_path: Path) -> None:
    path = tmp_path / "a.TextGrid"
    path.write_text(LONG, encoding="utf-8")
    assert _rows(read_textgrid(path)) == EXPECTED_LONG
    words = read_textgrid_labels(path, tier="words")
    assert [w.text for w in words] == ["", 'he said "hi" [1]']


def test_reads_short_format_first_interval_tier(tmp_path: Path) -> None:
    path = tmp_path / "short.TextGrid"
    path.write_text(SHORT, encoding="utf-8")
    assert _rows(read_textgrid(path)) == [
        ("pau", 0.0, 0.2),
        ("ah", 0.2, 0.9),
        ("m", 0.9, 1.5),
    ]


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be", "utf-8-sig", "utf-8"])
def test_reads_utf16_and_utf8_files(tmp_path: Path, encoding: str) -> None:
    path = tmp_path / "enc.TextGrid"
    data = LONG.replace("he said", "é ü 日本").encode(encoding)
    if encoding == "utf-16-be":
        data = b"\xfe\xff" + data
    path.write_bytes(data)
    assert _rows(read_textgrid(path)) == EXPECTED_LONG
    assert read_textgrid_labels(path, tier="words")[1].text.startswith("é ü 日本")


def test_tier_errors_name_the_tiers(tmp_path: Path) -> None:
    path = tmp_path / "a.TextGrid"
    path.write_text(LONG, encoding="utf-8")
    with pytest.raises(
        LabelError, match="no interval tier named 'phonemes'.*'words', 'phones'"
    ):
        read_textgrid(path, tier="phonemes")
    with pytest.raises(UnknownPhoneError, match="he said"):
        read_textgrid(path, tier="words")
    only_points = tmp_path / "points.TextGrid"
    only_points.write_text(
        SHORT.split('"IntervalTier"')[0].replace("\n2\n", "\n1\n", 1)
    )
    with pytest.raises(LabelError, match="no interval tier"):
        read_textgrid(only_points)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("hello", "not a Praat text file"),
        ('File type = "Sound"', "not a Praat text file"),
        ('File type = "ooTextFile"\nObject class = "Sound"\n', "not a TextGrid"),
        (LONG[: LONG.index("intervals [3]")], "file ends where"),
        (
            LONG.replace(
                'class = "IntervalTier"\n        name = "words"',
                'class = "Foo"\n        name = "words"',
            ),
            "unknown class 'Foo'",
        ),
        (LONG.replace("xmin = 0.35", "xmin = 0.3"), "starts before"),
        (LONG.replace("xmax = 0.6", "xmax = 0.1"), "must be after"),
    ],
)
def test_malformed_files_raise_label_errors(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bad.TextGrid"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(LabelError, match=message):
        read_textgrid(path)


def test_binary_and_missing_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "bin.TextGrid"
    path.write_bytes(b"ooBinaryFile\x08TextGrid\x00\x01")
    with pytest.raises(LabelError, match="binary"):
        read_textgrid(path)
    with pytest.raises(LabelError, match="cannot read"):
        read_textgrid(tmp_path / "absent.TextGrid")


def test_export_round_trips_exactly(
    tmp_path: Path, clip_file: Callable[[str, str], Path]
) -> None:
    timeline = read_pocketsphinx_json(clip_file("0870", ".phone.json"))
    path = tmp_path / "out.TextGrid"
    write_textgrid(path, timeline)
    text = path.read_text(encoding="utf-8")
    assert text.startswith('File type = "ooTextFile"\nObject class = "TextGrid"\n')
    assert 'name = "phones"' in text and 'text = "pau"' in text
    assert read_textgrid(path) == timeline
    assert format_textgrid(timeline, tier="p") == text.replace(
        'name = "phones"', 'name = "p"'
    )


def test_manual_correction_is_edit_and_reimport(tmp_path: Path) -> None:
    """Write, edit in place as a person in Praat would (move a boundary, relabel), read back."""
    timeline = PhoneTimeline(
        (
            PhoneInterval(phone=Phone.PAU, start_s=0.0, end_s=0.21),
            PhoneInterval(phone=Phone.HH, start_s=0.21, end_s=0.27),
            PhoneInterval(phone=Phone.IY, start_s=0.27, end_s=0.33),
            PhoneInterval(phone=Phone.PAU, start_s=0.33, end_s=0.5),
        )
    )
    path = tmp_path / "take.TextGrid"
    write_textgrid(path, timeline)
    edited = (
        path.read_text(encoding="utf-8")
        .replace("xmax = 0.27", "xmax = 0.25")  # hh ends earlier ...
        .replace("xmin = 0.27", "xmin = 0.25")  # ... and iy starts there
        .replace('text = "iy"', 'text = "IH1"')  # relabelled with a CMU code
    )
    path.write_text(edited, encoding="utf-16")  # Praat saves non-ASCII edits as UTF-16
    corrected = read_textgrid(path)
    assert _rows(corrected) == [
        ("pau", 0.0, 0.21),
        ("hh", 0.21, 0.25),
        ("ih", 0.25, 0.33),
        ("pau", 0.33, 0.5),
    ]


@pytest.mark.parametrize("clip", CLIPS)
def test_reads_pocketsphinx_to_textgrid_output(
    tmp_path: Path, clip_file: Callable[[str, str], Path], clip: str
) -> None:
    """pocketsphinx's own TextGrid writer (words + phones tiers, %g times) reads back."""
    source = clip_file(clip, ".phone.json")
    path = tmp_path / f"{clip}.TextGrid"
    with path.open("w", encoding="utf-8") as f:
        json_to_textgrid(json.loads(source.read_text()), f)
    from_textgrid = read_textgrid(
        path
    )  # picks the "phones" tier, not the first ("words")
    from_json = read_pocketsphinx_json(source)
    assert from_textgrid.phones == from_json.phones
    pairs = list(zip(from_textgrid.intervals, from_json.intervals, strict=True))
    for a, b in pairs:
        assert a.start_s == pytest.approx(b.start_s, abs=1e-5)
    # The same boundaries; the writer extends the final pause to the utterance's end.
    for a, b in pairs[:-1]:
        assert a.end_s == pytest.approx(b.end_s, abs=1e-5)
    assert pairs[-1][0].end_s >= pairs[-1][1].end_s
