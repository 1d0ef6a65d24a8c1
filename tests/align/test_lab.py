"""Festival, HTK and seconds ``.lab`` files, and pocketsphinx's voice-activity labels."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import soundfile
from physeme.align import (
    Label,
    LabelError,
    UnknownPhoneError,
    read_lab,
    read_lab_labels,
    read_pocketsphinx_json,
)

CLIPS = ("0870", "0880", "0890", "0920", "0930")


def _rows(path: Path) -> list[tuple[str, float, float]]:
    return [(i.phone.value, i.start_s, i.end_s) for i in read_lab(path).intervals]


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "x.lab"
    path.write_text(text, encoding="utf-8")
    return path


def test_festival_with_header(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "separator ;\nnfields 1\n#\n"
        "    0.235689  125 pau\n    0.300000  125 hh ; score 0.3\n    0.420000  125 ax\n"
        "    0.420000  125 ax\n    0.800000  125 h#\n",
    )
    assert _rows(path) == [
        ("pau", 0.0, 0.235689),
        ("hh", 0.235689, 0.3),
        ("ah", 0.3, 0.42),
        ("pau", 0.42, 0.8),
    ]


def test_festival_without_header_and_two_columns(tmp_path: Path) -> None:
    assert _rows(_write(tmp_path, "0.235689 125 pau\n0.5 125 m\n")) == [
        ("pau", 0.0, 0.235689),
        ("m", 0.235689, 0.5),
    ]
    assert _rows(_write(tmp_path, "0.2 pau\n\n0.5 AA1\n")) == [
        ("pau", 0.0, 0.2),
        ("aa", 0.2, 0.5),
    ]


def test_htk_100ns_units(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "0 2100000 sil -123.4\n2100000 2700000 HH\n2700000 3300000 sil-iy+w\n"
        "3300000 4000000 sp\n///\n0 4000000 other\n",
    )
    assert _rows(path) == [
        ("pau", 0.0, 0.21),
        ("hh", 0.21, 0.27),
        ("iy", 0.27, 0.33),
        ("pau", 0.33, 0.4),
    ]


def test_seconds_start_end_with_gaps(tmp_path: Path) -> None:
    path = _write(tmp_path, "0.21\t0.27\tHH\n0.27\t0.33\tIY\n0.5\t0.6\tsil\n")
    assert _rows(path) == [("hh", 0.21, 0.27), ("iy", 0.27, 0.33), ("pau", 0.33, 0.6)]


def test_seconds_point_labels_mark_region_starts(tmp_path: Path) -> None:
    path = _write(tmp_path, "0.25\t0.25\tsil\n0.4\t0.4\tm\n0.9\t0.9\tsil\n")
    assert read_lab_labels(path) == [Label("sil", 0.25, 0.4), Label("m", 0.4, 0.9)]
    assert read_lab_labels(path, end_s=1.2)[-1] == Label("sil", 0.9, 1.2)
    assert _rows(path) == [("pau", 0.25, 0.4), ("m", 0.4, 0.9)]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no label rows"),
        ("#\n", "no label rows"),
        ("hello world\n", "not a Festival, HTK or seconds label row"),
        (
            "0 100 sil\n100 x sil\n",
            ":2: expected 'START END LABEL' with integer 100-ns",
        ),
        ("0.1 0.2 sil\n0.2 sil\n", ":2: expected 'START END LABEL' with seconds"),
        ("#\n0.1 125 pau\nfoo 125 m\n", ":3: expected 'END"),
        ("0.0 0.5 m\n0.3 0.6 n\n", "starts before"),
    ],
)
def test_malformed_label_files(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(LabelError, match=message):
        read_lab(_write(tmp_path, text))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(LabelError, match="cannot read label file"):
        read_lab(tmp_path / "absent.lab")


@pytest.mark.parametrize("clip", CLIPS)
def test_shared_voice_activity_labels(
    clip_file: Callable[[str, str], Path], clip: str
) -> None:
    """The data's .lab files are point labels (speech / silence onsets) in seconds.

    They come from a voice-activity detector, not the aligner: the speech region they mark
    agrees with the reference alignment's first and last phone within 80 ms.
    """
    path = clip_file(clip, ".lab")
    duration_s = soundfile.info(str(clip_file(clip, ".wav"))).duration
    speech, silence = read_lab_labels(path, end_s=duration_s)
    assert (speech.text, silence.text) == ("speech", "silence")
    assert speech.end_s == silence.start_s and silence.end_s == duration_s
    assert read_lab_labels(path) == [speech]
    with pytest.raises(UnknownPhoneError, match="'speech'"):
        read_lab(path)
    phones = [
        i
        for i in read_pocketsphinx_json(clip_file(clip, ".phone.json")).intervals
        if not i.phone.is_pause
    ]
    assert abs(speech.start_s - phones[0].start_s) < 0.08
    assert abs(speech.end_s - phones[-1].end_s) < 0.08
