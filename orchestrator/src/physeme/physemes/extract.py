"""Cut a take's activation signals into physemes, one per phone occurrence.

For every interval ``[t0, t1)`` of a take's :class:`~physeme.align.PhoneTimeline` (pauses
included: they become pause physemes) the signals over ``[t0 − lead_in, t1 + lead_out]``
are kept, where each lead is the neighbour's whole body, at most
:attr:`ExtractOptions.max_lead_s`, and none where there is no neighbour. Arrangement
later clamps the leads further (to 20 % of the neighbour's body in the target), so
generous leads here only cost storage.

Frame f of a take is at ``f / rate_hz`` seconds. Head velocities come from the take's
head poses by forward differences (:func:`~physeme.physemes.rigid.head_velocities`);
quality comes from the inverse solve's per-frame marker residual and status.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray

from physeme.align.phones import PhoneInterval, PhoneTimeline
from physeme.jobs.states import FrameStatus
from physeme.physemes.errors import PhysemeInputError
from physeme.physemes.physeme import (
    JAW_PARAMETERS,
    Physeme,
    first_frame_at_or_after,
    last_frame_at_or_before,
)
from physeme.physemes.rigid import head_velocities


@dataclasses.dataclass(frozen=True)
class ExtractOptions:
    """How physemes are cut.

    Attributes:
        max_lead_s: Longest lead-in or lead-out kept, seconds (a lead is otherwise the
            neighbour's whole body).
        residual_reference_mm: Marker RMS (mm) at which a physeme's quality halves:
            ``quality = (1 − failed_fraction) / (1 + residual_rms_mm / reference)``.
        include_pauses: Also cut pause physemes from the take's silences.
        body_end_tolerance_s: How far a phone may end after the last frame's interval
            (``frames / rate``) and still be cut; phones further out are dropped.
    """

    max_lead_s: float = 0.3
    residual_reference_mm: float = 1.0
    include_pauses: bool = True
    body_end_tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        if not (self.max_lead_s >= 0 and math.isfinite(self.max_lead_s)):
            raise ValueError(f"max_lead_s must be finite and >= 0, got {self.max_lead_s}")
        if not self.residual_reference_mm > 0:
            raise ValueError(f"residual_reference_mm must be > 0, got {self.residual_reference_mm}")
        if not self.body_end_tolerance_s >= 0:
            raise ValueError(f"body_end_tolerance_s must be >= 0, got {self.body_end_tolerance_s}")


@dataclasses.dataclass(frozen=True, eq=False)
class TakeSignals:
    """The inverse solution of one take, frame by frame, as extraction reads it.

    Attributes:
        take: The take's name (unique among the takes of a rebuild).
        rate_hz: Frames per second.
        activations: (frames, muscles) float32 muscle activations in [0, 1].
        jaw: (frames, 3) jaw parameters; stored float32.
        head_poses: (frames, 4, 4) float64 head → world transforms, metres; NaN where
            unknown; None when the take has none (the head is then at rest).
        marker_rms_mm: (frames,) float64 RMS marker residual per frame, mm; NaN where
            unknown; None when not known for the take.
        status: One :class:`~physeme.jobs.FrameStatus` per frame; None: all converged.
        take_id: The take's id in the store, if it has one.
    """

    take: str
    rate_hz: float
    activations: NDArray[np.float32]
    jaw: NDArray[np.float32]
    head_poses: NDArray[np.float64] | None = None
    marker_rms_mm: NDArray[np.float64] | None = None
    status: Sequence[FrameStatus] | None = None
    take_id: int | None = None

    def __post_init__(self) -> None:
        where = f"take {self.take}"
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise PhysemeInputError(f"{where}: rate_hz must be > 0, got {self.rate_hz}")
        if self.activations.ndim != 2 or self.activations.shape[0] < 1:
            raise PhysemeInputError(
                f"{where}: activations must be (frames, muscles), got {self.activations.shape}"
            )
        frames = self.frame_count
        if self.jaw.shape != (frames, JAW_PARAMETERS):
            raise PhysemeInputError(f"{where}: jaw must be ({frames}, 3), got {self.jaw.shape}")
        if self.head_poses is not None and self.head_poses.shape != (frames, 4, 4):
            raise PhysemeInputError(
                f"{where}: head_poses must be ({frames}, 4, 4), got {self.head_poses.shape}"
            )
        if self.marker_rms_mm is not None and self.marker_rms_mm.shape != (frames,):
            raise PhysemeInputError(
                f"{where}: marker_rms_mm must be ({frames},), got {self.marker_rms_mm.shape}"
            )
        if self.status is not None and len(self.status) != frames:
            raise PhysemeInputError(
                f"{where}: status must have {frames} entries, got {len(self.status)}"
            )

    @property
    def frame_count(self) -> int:
        """Frames in the take."""
        return int(self.activations.shape[0])

    @property
    def muscle_count(self) -> int:
        """Muscles per frame."""
        return int(self.activations.shape[1])

    def failed_mask(self) -> NDArray[np.bool_]:
        """(frames,) True where the frame's solve failed."""
        if self.status is None:
            return np.zeros(self.frame_count, dtype=bool)
        return np.array([FrameStatus(s) is FrameStatus.FAILED for s in self.status], dtype=bool)


@dataclasses.dataclass(frozen=True)
class TakeExtraction:
    """What :func:`extract_physemes` made of one take.

    Attributes:
        physemes: One per phone interval, in time order (pauses included unless
            :attr:`ExtractOptions.include_pauses` is off).
        dropped: Intervals not cut because the signal does not reach them.
    """

    physemes: tuple[Physeme, ...]
    dropped: tuple[PhoneInterval, ...]


def extract_physemes(
    take: TakeSignals, timeline: PhoneTimeline, options: ExtractOptions | None = None
) -> TakeExtraction:
    """Cuts one take into physemes.

    Args:
        take: The take's per-frame solution.
        timeline: Its phones, seconds from the take's first frame.
        options: Lead lengths and the quality scale.

    Returns:
        The physemes and the intervals the signal does not cover.
    """
    options = options if options is not None else ExtractOptions()
    rate = take.rate_hz
    frames = take.frame_count
    last_time = (frames - 1) / rate
    activations = np.asarray(take.activations, dtype=np.float32)
    jaw = np.asarray(take.jaw, dtype=np.float32)
    if take.head_poses is not None:
        linear_t, angular_t = head_velocities(
            torch.from_numpy(np.asarray(take.head_poses, dtype=np.float64)), rate
        )
        linear = linear_t.numpy().astype(np.float32)
        angular = angular_t.numpy().astype(np.float32)
    else:
        linear = np.zeros((frames, 3), dtype=np.float32)
        angular = np.zeros((frames, 3), dtype=np.float32)
    failed = take.failed_mask()
    rms = (
        np.asarray(take.marker_rms_mm, dtype=np.float64) if take.marker_rms_mm is not None else None
    )

    intervals = timeline.intervals
    physemes: list[Physeme] = []
    dropped: list[PhoneInterval] = []
    for index, interval in enumerate(intervals):
        if interval.phone.is_pause and not options.include_pauses:
            continue
        t0, t1 = interval.start_s, interval.end_s
        if (
            first_frame_at_or_after(t0, rate) > frames - 1
            or t1 > frames / rate + options.body_end_tolerance_s
        ):
            dropped.append(interval)
            continue
        left = intervals[index - 1] if index > 0 else None
        right = intervals[index + 1] if index + 1 < len(intervals) else None
        lead_in = 0.0 if left is None else min(options.max_lead_s, left.duration_s, t0)
        lead_out = (
            0.0
            if right is None
            else max(0.0, min(options.max_lead_s, right.duration_s, last_time - t1))
        )
        first = max(0, last_frame_at_or_before(t0 - lead_in, rate))
        last = min(frames - 1, first_frame_at_or_after(t1 + lead_out, rate))
        span = slice(first, last + 1)
        quality, rms_mm, max_mm, failed_fraction = _quality(
            failed[span], None if rms is None else rms[span], options.residual_reference_mm
        )
        physemes.append(
            Physeme(
                label=interval.phone,
                left=None if left is None else left.phone,
                right=None if right is None else right.phone,
                take=take.take,
                rate_hz=rate,
                start_frame=first,
                t0_s=t0,
                t1_s=t1,
                lead_in_s=lead_in,
                lead_out_s=lead_out,
                activations=activations[span].copy(),
                jaw=jaw[span].copy(),
                head_linear_velocity=linear[span].copy(),
                head_angular_velocity=angular[span].copy(),
                has_head_motion=take.head_poses is not None,
                quality=quality,
                residual_rms_mm=rms_mm,
                residual_max_mm=max_mm,
                failed_fraction=failed_fraction,
                take_id=take.take_id,
            )
        )
    return TakeExtraction(physemes=tuple(physemes), dropped=tuple(dropped))


def _quality(
    failed: NDArray[np.bool_], rms: NDArray[np.float64] | None, reference_mm: float
) -> tuple[float, float | None, float | None, float]:
    """``(quality, residual_rms_mm, residual_max_mm, failed_fraction)`` of a span's frames."""
    count = int(failed.shape[0])
    failed_fraction = float(failed.sum()) / count
    if rms is None:
        return 1.0 - failed_fraction, None, None, failed_fraction
    usable = ~failed & np.isfinite(rms)
    if not usable.any():
        return 0.0, None, None, failed_fraction
    values = rms[usable]
    rms_mm = float(np.sqrt(np.mean(values**2)))
    quality = (1.0 - failed_fraction) / (1.0 + rms_mm / reference_mm)
    return quality, rms_mm, float(values.max()), failed_fraction
