"""``MarkerTake``: one captured take of marker trajectories, with its audio and labels.

Everything downstream of import (head stabilization, inverse solves, physemes) sees
markers only through this type: positions in millimetres in the model's axes, NaN
where a marker was not seen, and the marker names in column order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # physeme.align imports scipy.signal (seconds); only labels need it
    from physeme.align.phones import PhoneTimeline


@dataclasses.dataclass(frozen=True)
class AudioTrack:
    """A take's audio file, checked to be readable; the samples stay in the file.

    Attributes:
        path: The WAV file.
        sample_rate_hz: Samples per second per channel.
        samples: Samples per channel.
        channels: Number of channels.
    """

    path: Path
    sample_rate_hz: int
    samples: int
    channels: int

    @property
    def duration_s(self) -> float:
        """Length of the recording in seconds."""
        return self.samples / self.sample_rate_hz


@dataclasses.dataclass(frozen=True, eq=False)
class MarkerTake:
    """Marker trajectories of one take, plus optional audio, transcript and phone labels.

    The positions array is made read-only on construction, so a take can be shared
    freely; derive a changed take with :func:`dataclasses.replace`.

    Attributes:
        positions: frames × markers × 3, float64, millimetres, model axes (see ``axes``).
            NaN marks a missing sample; a sample is either fully present or all-NaN.
        marker_names: One unique name per marker column.
        rate_hz: Marker frames per second.
        source: The file the markers came from (None for generated takes).
        source_units: Length unit of the source file ("mm", "cm" or "m"); positions are
            always converted to millimetres.
        axes: The :class:`~physeme.capture.axes.AxisMap` spec that took the source's axes to
            these positions ("x,y,z" = as in the file).
        first_frame: The source's frame number of row 0 (C3D and TRC count from 1).
        audio: The take's audio, if attached.
        transcript: What was said, one line of words, if attached.
        phones: The phone timeline, seconds from frame 0 (audio time 0), if attached.
    """

    positions: NDArray[np.float64]
    marker_names: tuple[str, ...]
    rate_hz: float
    source: Path | None = None
    source_units: str = "mm"
    axes: str = "x,y,z"
    first_frame: int = 1
    audio: AudioTrack | None = None
    transcript: str | None = None
    phones: PhoneTimeline | None = None

    def __post_init__(self) -> None:
        positions = np.array(self.positions, dtype=np.float64, copy=True)
        if positions.ndim != 3 or positions.shape[2] != 3:
            raise ValueError(f"positions must be frames × markers × 3, got {positions.shape}")
        if positions.shape[1] != len(self.marker_names):
            raise ValueError(
                f"{positions.shape[1]} marker columns but {len(self.marker_names)} names"
            )
        if len(set(self.marker_names)) != len(self.marker_names):
            raise ValueError("marker names must be unique")
        if np.isinf(positions).any():
            raise ValueError("positions must be finite numbers or NaN (missing), not infinite")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        # A partly missing sample (one NaN coordinate) is treated as missing altogether.
        positions[np.isnan(positions).any(axis=2)] = np.nan
        positions.setflags(write=False)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "marker_names", tuple(self.marker_names))
        object.__setattr__(self, "rate_hz", float(self.rate_hz))

    @property
    def n_frames(self) -> int:
        """Number of frames (rows of ``positions``)."""
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        """Number of markers (columns of ``positions``)."""
        return int(self.positions.shape[1])

    @property
    def duration_s(self) -> float:
        """Length of the take in seconds: frames / rate (each frame covers 1/rate)."""
        return self.n_frames / self.rate_hz

    def times_s(self) -> NDArray[np.float64]:
        """Time of each frame in seconds from frame 0, shape (frames,)."""
        return np.arange(self.n_frames, dtype=np.float64) / self.rate_hz

    def visible(self) -> NDArray[np.bool_]:
        """Which samples are present, frames × markers, bool."""
        return ~np.isnan(self.positions[:, :, 0])

    def missing_fraction(self) -> float:
        """Fraction of all marker samples that are missing, in [0, 1] (0 for an empty take)."""
        if self.positions.shape[0] * self.positions.shape[1] == 0:
            return 0.0
        return float(1.0 - self.visible().mean())

    def missing_fraction_per_marker(self) -> NDArray[np.float64]:
        """Fraction of frames in which each marker is missing, shape (markers,), in [0, 1]."""
        if self.n_frames == 0:
            return np.zeros(self.n_markers)
        return np.asarray(1.0 - self.visible().mean(axis=0), dtype=np.float64)

    def jitter_mm(self) -> NDArray[np.float64]:
        """Frame-to-frame jitter of each marker, shape (markers,), millimetres.

        The RMS over time of the 3-D second difference |x[t+1] − 2 x[t] + x[t−1]|,
        using only triples of consecutive visible samples. For white noise of standard
        deviation σ per axis this is √18 σ; true motion adds |acceleration| / rate²,
        small at capture rates. NaN for a marker without three consecutive samples.
        """
        p = self.positions
        if p.shape[0] < 3:
            return np.full(self.n_markers, np.nan)
        second = p[2:] - 2.0 * p[1:-1] + p[:-2]
        squared = np.sum(second * second, axis=2)
        counts = np.sum(~np.isnan(squared), axis=0)
        sums = np.nansum(squared, axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(sums / counts)
        return np.where(counts > 0, rms, np.nan)

    def marker_index(self, names: Sequence[str]) -> list[int]:
        """Column indices of ``names``; raises KeyError naming the first unknown one."""
        lookup = {name: i for i, name in enumerate(self.marker_names)}
        indices = []
        for name in names:
            if name not in lookup:
                raise KeyError(f"no marker named {name!r}")
            indices.append(lookup[name])
        return indices
