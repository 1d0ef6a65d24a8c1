"""Marker-name maps: from a capture file's marker names to a model's marker layout.

A map file is a flat JSON object or TOML table, one entry per model marker, in the
model's order::

    {"forehead_left": "LFHD", "forehead_right": "RFHD", "nose_bridge": "NOSE"}

    # TOML: quote names that are not bare keys
    forehead_left = "LFHD"
    "upper_lip:mid" = "ULIP"
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake


class MarkerMap(BaseModel):
    """Which file marker feeds each model marker.

    Attributes:
        pairs: Model marker name → file marker name, in the model's marker order.
        source: The map file it was read from, if any (used in error messages).
    """

    model_config = ConfigDict(frozen=True)

    pairs: dict[str, str] = Field(
        description="Model marker name -> capture file marker name, in model marker order."
    )
    source: Path | None = Field(default=None, description="The file the map was read from.")


def load_marker_map(path: Path | str) -> MarkerMap:
    """Reads a marker map from a .json or .toml file (layout in the module docstring).

    Raises:
        CaptureError: The file is missing, not valid JSON/TOML, not a flat table of
            names, maps a model marker twice, or feeds two model markers from one file
            marker.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureError.in_file(path, "no such file")
    suffix = path.suffix.lower()
    duplicates: list[str] = []

    def pairs_hook(items: list[tuple[str, object]]) -> dict[str, object]:
        seen: dict[str, object] = {}
        for key, value in items:
            if key in seen:
                duplicates.append(key)
            seen[key] = value
        return seen

    try:
        text = path.read_text(encoding="utf-8")
        if suffix == ".json":
            raw: object = json.loads(text, object_pairs_hook=pairs_hook)
        elif suffix == ".toml":
            raw = tomllib.loads(text)
        else:
            raise CaptureError.in_file(path, "marker map must be a .json or .toml file")
    except UnicodeDecodeError:
        raise CaptureError.in_file(path, "is not a text file (not UTF-8)") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise CaptureError.in_file(path, f"is not valid {suffix[1:].upper()} ({err})") from None
    if duplicates:
        raise CaptureError.in_file(path, f"maps model markers more than once: {duplicates}")
    try:
        marker_map = MarkerMap.model_validate({"pairs": raw, "source": path})
    except ValidationError:
        raise CaptureError.in_file(
            path, 'marker map must be a flat table of "model_marker": "file_marker" names'
        ) from None
    targets = list(marker_map.pairs.values())
    shared = sorted({t for t in targets if targets.count(t) > 1})
    if shared:
        raise CaptureError.in_file(
            path, f"feeds several model markers from one file marker: {shared}"
        )
    return marker_map


def map_markers(
    take: MarkerTake, marker_map: MarkerMap, model_markers: Sequence[str] | None = None
) -> MarkerTake:
    """Selects and renames a take's markers into a model's marker layout.

    Args:
        take: The imported take, with the file's marker names.
        marker_map: Model marker → file marker.
        model_markers: The model's marker names in its order; default: the map's order.
            Every one must be in the map, and the map must name no others.

    Returns:
        A take with exactly the model's markers, named and ordered as in the model.
        File markers the map does not mention are dropped.

    Raises:
        CaptureError: One line listing every problem: file markers the map names that
            the take lacks, model markers the map does not cover, map entries that are
            not model markers.
    """
    order = list(marker_map.pairs) if model_markers is None else list(model_markers)
    absent_in_take = [f for f in marker_map.pairs.values() if f not in take.marker_names]
    uncovered = [m for m in order if m not in marker_map.pairs]
    extra = [m for m in marker_map.pairs if m not in order]
    problems = []
    if absent_in_take:
        problems.append(f"file markers not in {take.source or 'the take'}: {absent_in_take}")
    if uncovered:
        problems.append(f"model markers the map does not cover: {uncovered}")
    if extra:
        problems.append(f"map entries that are not model markers: {extra}")
    if problems:
        where = marker_map.source if marker_map.source is not None else "marker map"
        raise CaptureError.in_file(where, "; ".join(problems))
    columns = take.marker_index([marker_map.pairs[m] for m in order])
    return dataclasses.replace(
        take, positions=take.positions[:, columns], marker_names=tuple(order)
    )
