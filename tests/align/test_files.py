"""Physeme timeline JSON files and read_timeline's choice by suffix."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from physeme.align import (
    LabelError,
    read_pocketsphinx_json,
    read_timeline,
    read_timeline_json,
    write_textgrid,
    write_timeline_json,
)


def test_json_file_round_trip(
    tmp_path: Path, clip_file: Callable[[str, str], Path]
) -> None:
    timeline = read_pocketsphinx_json(clip_file("0930", ".phone.json"))
    path = tmp_path / "take.json"
    write_timeline_json(path, timeline)
    assert path.read_text().lstrip().startswith("[")
    assert read_timeline_json(path) == timeline
    assert read_timeline(path) == timeline


def test_read_timeline_by_suffix(
    tmp_path: Path, clip_file: Callable[[str, str], Path]
) -> None:
    source = clip_file("0880", ".phone.json")
    timeline = read_pocketsphinx_json(source)
    assert read_timeline(source) == timeline
    grid = tmp_path / "take.TextGrid"
    write_textgrid(grid, timeline)
    assert read_timeline(grid) == timeline
    lab = tmp_path / "take.lab"
    lab.write_text("0 2100000 sil\n2100000 2700000 hh\n")
    assert [p.value for p in read_timeline(lab).phones] == ["pau", "hh"]
    with pytest.raises(LabelError, match=r"unknown label file type '.csv'"):
        read_timeline(tmp_path / "take.csv")


def test_bad_timeline_json(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('[{"phone": "hh", "start_s": 0.2, "end_s": 0.1}]')
    with pytest.raises(LabelError, match="not a phone timeline: 0: .*must be after"):
        read_timeline(path)
    path.write_text('[{"phone": "AH0", "start_s": 0.0, "end_s": 0.1}]')
    with pytest.raises(LabelError, match="not a phone timeline: 0.phone"):
        read_timeline_json(path)
    with pytest.raises(LabelError, match="cannot read"):
        read_timeline(tmp_path / "absent.json")
