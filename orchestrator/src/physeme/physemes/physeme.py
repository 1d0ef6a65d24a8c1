"""The :class:`Physeme`: one phone occurrence's signals with their context (numpy only)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from physeme.align.phones import Phone

#: Two frame positions closer than this (in frames) are equal when frames are counted.
FRAME_EPS = 1e-6

#: Jaw parameters per frame (opening angle, left and right condyle slide).
JAW_PARAMETERS = 3


def first_frame_at_or_after(time_s: float, rate_hz: float) -> int:
    """Index of the first frame whose time ``f / rate_hz`` is ≥ ``time_s`` (tolerant)."""
    return math.ceil(time_s * rate_hz - FRAME_EPS)


def last_frame_at_or_before(time_s: float, rate_hz: float) -> int:
    """Index of the last frame whose time ``f / rate_hz`` is ≤ ``time_s`` (tolerant)."""
    return math.floor(time_s * rate_hz + FRAME_EPS)


@dataclasses.dataclass(frozen=True, eq=False)
class Physeme:
    """A phone occurrence of a take: the signals over ``[t0 − lead_in, t1 + lead_out]``.

    Frame f of the take is at ``f / rate_hz`` seconds; sample k of the arrays is take
    frame ``start_frame + k``. The samples cover the whole span (the first at or before
    ``t0 − lead_in``, the last at or after ``t1 + lead_out``), so the signal can be
    evaluated anywhere in the span by linear interpolation.

    Attributes:
        label: The phone of the body.
        left: The previous phone of the take (the context), None at the take's start.
        right: The next phone, None at the take's end.
        take: Name of the take it was cut from.
        rate_hz: Samples per second (the take's frame rate).
        start_frame: Take frame of sample 0.
        t0_s: Body start, seconds in the take.
        t1_s: Body end (exclusive), seconds in the take.
        lead_in_s: Padding before the body, seconds (into the left neighbour).
        lead_out_s: Padding after the body, seconds (into the right neighbour).
        activations: (samples, muscles) float32 muscle activations in [0, 1].
        jaw: (samples, 3) float32 jaw parameters (rad, m, m).
        head_linear_velocity: (samples, 3) float32, m/s, in the head's frame.
        head_angular_velocity: (samples, 3) float32, rad/s, in the head's frame.
        has_head_motion: False when the take had no head poses (velocities are zero).
        quality: In [0, 1]: ``(1 − failed_fraction) / (1 + residual_rms_mm / reference)``
            (see :class:`~physeme.physemes.extract.ExtractOptions`); 1 is a perfect fit.
        residual_rms_mm: RMS over the span's usable frames of their marker RMS, mm; None
            when unknown (no residuals given, or no usable frame).
        residual_max_mm: Largest marker RMS of a usable frame in the span, mm, or None.
        failed_fraction: Share of the span's frames whose solve failed.
        take_id: The take's id in the store, when it came from the store.
    """

    label: Phone
    left: Phone | None
    right: Phone | None
    take: str
    rate_hz: float
    start_frame: int
    t0_s: float
    t1_s: float
    lead_in_s: float
    lead_out_s: float
    activations: NDArray[np.float32]
    jaw: NDArray[np.float32]
    head_linear_velocity: NDArray[np.float32]
    head_angular_velocity: NDArray[np.float32]
    has_head_motion: bool
    quality: float
    residual_rms_mm: float | None
    residual_max_mm: float | None
    failed_fraction: float
    take_id: int | None = None

    def __post_init__(self) -> None:
        samples = self.activations.shape[0]
        if self.activations.ndim != 2 or samples < 1:
            raise ValueError(
                f"activations: expected (samples, muscles), got {self.activations.shape}"
            )
        for name in ("jaw", "head_linear_velocity", "head_angular_velocity"):
            value: NDArray[np.float32] = getattr(self, name)
            if value.shape != (samples, 3):
                raise ValueError(f"{name}: expected ({samples}, 3), got {value.shape}")
        if not (self.t1_s > self.t0_s and self.lead_in_s >= 0 and self.lead_out_s >= 0):
            raise ValueError(
                f"bad body or leads: [{self.t0_s}, {self.t1_s}), "
                f"lead-in {self.lead_in_s}, lead-out {self.lead_out_s}"
            )

    @property
    def sample_count(self) -> int:
        """Samples in the arrays."""
        return int(self.activations.shape[0])

    @property
    def muscle_count(self) -> int:
        """Muscles per sample."""
        return int(self.activations.shape[1])

    @property
    def duration_s(self) -> float:
        """Length of the body, seconds."""
        return self.t1_s - self.t0_s

    @property
    def span_start_s(self) -> float:
        """``t0 − lead_in``, seconds in the take."""
        return self.t0_s - self.lead_in_s

    @property
    def span_end_s(self) -> float:
        """``t1 + lead_out``, seconds in the take."""
        return self.t1_s + self.lead_out_s

    @property
    def body_samples(self) -> tuple[int, int]:
        """``[start, end)`` sample indices of the frames inside the body ``[t0, t1)``."""
        start = first_frame_at_or_after(self.t0_s, self.rate_hz) - self.start_frame
        end = first_frame_at_or_after(self.t1_s, self.rate_hz) - self.start_frame
        return max(0, start), min(self.sample_count, end)

    @property
    def is_pause(self) -> bool:
        """Whether this is a pause (silence) physeme."""
        return self.label.is_pause

    def sample_times_s(self) -> NDArray[np.float64]:
        """(samples,) take time of each sample, seconds."""
        return (self.start_frame + np.arange(self.sample_count)) / self.rate_hz

    def signal(self) -> NDArray[np.float32]:
        """(samples, muscles + 3 + 3 + 3) float32: activations | jaw | linear | angular.

        The channel stack that arrangement blends (every channel with the same weights).
        """
        return np.concatenate(
            (self.activations, self.jaw, self.head_linear_velocity, self.head_angular_velocity),
            axis=1,
        ).astype(np.float32, copy=False)
