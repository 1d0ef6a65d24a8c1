"""pocketsphinx JSON alignments: the shared .phone.json files, JSON Lines, word-only files."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from physeme.align import (
    LabelError,
    Phone,
    read_pocketsphinx_json,
    read_pocketsphinx_json_labels,
)

CLIPS = ("0870", "0880", "0890", "0920", "0930")


@pytest.mark.parametrize("clip", CLIPS)
def test_reads_shared_phone_alignments(
    clip_file: Callable[[str, str], Path], clip: str
) -> None:
    path = clip_file(clip, ".phone.json")
    data = json.loads(path.read_text())
    raw = [p for w in data["w"] for p in w["w"]]
    timeline = read_pocketsphinx_json(path)
    labels = read_pocketsphinx_json_labels(path)
    assert [label.text for label in labels] == [p["t"] for p in raw]
    speech = [p for p in raw if p["t"] != "SIL"]
    assert [p.value for p in timeline.phones if p is not Phone.PAU] == [
        p["t"].lower() for p in speech
    ]
    assert timeline.start_s == pytest.approx(raw[0]["b"])
    assert timeline.end_s == pytest.approx(raw[-1]["b"] + raw[-1]["d"])


def test_0880_reads_as_expected(clip_file: Callable[[str, str], Path]) -> None:
    timeline = read_pocketsphinx_json(clip_file("0880", ".phone.json"))
    head = [
        (i.phone.value, round(i.start_s, 3), round(i.end_s, 3))
        for i in timeline.intervals[:4]
    ]
    assert head == [
        ("pau", 0.0, 0.21),
        ("hh", 0.21, 0.27),
        ("iy", 0.27, 0.33),
        ("w", 0.33, 0.41),
    ]
    assert timeline.phones[8:11] == (Phone.T, Phone.PAU, Phone.AH)  # "not <sil> an(2)"


def test_word_alignment_without_phones_is_refused(librivox: Path) -> None:
    with pytest.raises(LabelError, match="has no phones.*-phone_align yes"):
        read_pocketsphinx_json(librivox / "test-main.json")


def test_json_lines_with_several_utterances(tmp_path: Path) -> None:
    def utterance(start: float) -> str:
        return json.dumps(
            {
                "b": start,
                "d": 0.3,
                "p": 1.0,
                "t": "he",
                "w": [
                    {
                        "b": start,
                        "d": 0.3,
                        "t": "he",
                        "w": [
                            {"b": start, "d": 0.1, "t": "HH"},
                            {"b": start + 0.1, "d": 0.2, "t": "IY"},
                        ],
                    }
                ],
            }
        )

    path = tmp_path / "two.json"
    path.write_text(utterance(0.0) + "\n\n" + utterance(1.0) + "\n")
    assert read_pocketsphinx_json(path).phones == (
        Phone.HH,
        Phone.IY,
        Phone.PAU,
        Phone.HH,
        Phone.IY,
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no utterances"),
        ("{not json", ":1: not a pocketsphinx"),
        ('{"b": 0}', ":1: not a pocketsphinx"),
    ],
)
def test_malformed_json(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(LabelError, match=message):
        read_pocketsphinx_json(path)
