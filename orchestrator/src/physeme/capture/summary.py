"""A take's vital statistics, as the JSON document ``physeme capture info`` prints."""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, Field

from physeme.capture.take import MarkerTake


class MarkerSummary(BaseModel):
    """One marker's gap and jitter figures."""

    name: str = Field(description="Marker name as in the file.")
    missing_fraction: float = Field(description="Fraction of frames where it is missing, 0..1.")
    jitter_mm: float | None = Field(
        description="RMS 3-D second difference, mm (None: never 3 consecutive samples)."
    )


class TakeSummary(BaseModel):
    """What a take holds and how clean it is."""

    source: str | None = Field(description="The marker file.")
    frames: int = Field(description="Number of frames.")
    rate_hz: float = Field(description="Frames per second.")
    duration_s: float = Field(description="frames / rate_hz, seconds.")
    markers: int = Field(description="Number of markers.")
    first_frame: int = Field(description="The file's frame number of the first frame.")
    source_units: str = Field(description="Length unit in the file (positions are mm).")
    axes: str = Field(description="Axis map applied from the file's axes.")
    missing_fraction: float = Field(description="Fraction of all marker samples missing, 0..1.")
    jitter_mm_median: float | None = Field(description="Median over markers of jitter_mm, mm.")
    per_marker: list[MarkerSummary] = Field(description="Per marker, in file order.")


def summarize(take: MarkerTake) -> TakeSummary:
    """Computes a take's :class:`TakeSummary`."""
    missing = take.missing_fraction_per_marker()
    jitter = take.jitter_mm()
    finite = jitter[np.isfinite(jitter)]
    return TakeSummary(
        source=str(take.source) if take.source is not None else None,
        frames=take.n_frames,
        rate_hz=take.rate_hz,
        duration_s=take.duration_s,
        markers=take.n_markers,
        first_frame=take.first_frame,
        source_units=take.source_units,
        axes=take.axes,
        missing_fraction=take.missing_fraction(),
        jitter_mm_median=float(np.median(finite)) if len(finite) else None,
        per_marker=[
            MarkerSummary(
                name=name,
                missing_fraction=float(missing[i]),
                jitter_mm=None if math.isnan(jitter[i]) else float(jitter[i]),
            )
            for i, name in enumerate(take.marker_names)
        ],
    )
