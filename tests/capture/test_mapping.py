"""Marker-name maps from JSON/TOML onto a model's layout, and their error messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.capture import (
    CaptureError,
    MarkerTake,
    load_marker_map,
    map_markers,
    read_c3d,
)


def test_json_map_selects_renames_and_orders(small_take: MarkerTake, tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_text('{"lip": "c:upper lip", "chin": "a", "brow": "e"}')
    marker_map = load_marker_map(path)
    mapped = map_markers(small_take, marker_map, ["brow", "chin", "lip"])
    assert mapped.marker_names == ("brow", "chin", "lip")
    np.testing.assert_array_equal(mapped.positions, small_take.positions[:, [4, 0, 2]], strict=True)
    default_order = map_markers(small_take, marker_map)
    assert default_order.marker_names == ("lip", "chin", "brow")


def test_toml_map_on_a_vendor_file(mocap: Path, tmp_path: Path) -> None:
    path = tmp_path / "map.toml"
    path.write_text('forehead_left = "LFHD"\nforehead_right = "RFHD"\n"head:back_left" = "LBHD"\n')
    take = read_c3d(mocap / "read_NOTworking2.c3d")
    mapped = map_markers(take, load_marker_map(path))
    assert mapped.marker_names == ("forehead_left", "forehead_right", "head:back_left")
    assert mapped.n_frames == 670


def test_errors_list_every_problem_in_one_line(small_take: MarkerTake, tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_text('{"lip": "c:upper lip", "chin": "zz", "brow": "e", "nose": "yy"}')
    with pytest.raises(CaptureError) as info:
        map_markers(small_take, load_marker_map(path), ["lip", "chin", "brow", "cheek"])
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert "file markers not in the take: ['zz', 'yy']" in message
    assert "model markers the map does not cover: ['cheek']" in message
    assert "map entries that are not model markers: ['nose']" in message


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("dup.json", '{"a": "x", "a": "y"}', "maps model markers more than once: ['a']"),
        ("shared.json", '{"a": "x", "b": "x"}', "one file marker: ['x']"),
        ("nested.json", '{"a": {"b": "c"}}', "flat table"),
        ("list.json", '["a"]', "flat table"),
        ("broken.json", '{"a": ', "is not valid JSON"),
        ("broken.toml", "a = ", "is not valid TOML"),
        ("map.yaml", "a: b", "must be a .json or .toml file"),
    ],
)
def test_bad_map_files(tmp_path: Path, name: str, text: str, message: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(CaptureError) as info:
        load_marker_map(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)
