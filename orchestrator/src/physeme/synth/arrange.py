"""Arrangement: place one physeme per phone of a target timeline and blend them.

For slot i (the target interval ``[s_i, e_i)``) with physeme p (body ``[t0, t1)`` in its
take, leads ``lead_in``, ``lead_out``):

* **time scaling** — one factor for body and leads, ``k_i = (e_i − s_i) / (t1 − t0)``;
  target time t reads the physeme at take time ``t0 + (t − s_i) / k_i``;
* **bodies contiguous** — slot i's body is exactly ``[s_i, e_i)``;
* **leads clamped** — the scaled lead-in is cut to ``lead_clamp_fraction`` (20 %) of
  the previous slot's length, the lead-out to that of the next slot's; none at the ends;
* **weights** — 1 on the body, down to 0 at the ends of the (clamped) leads along the
  smoothstep ``w(s) = 3s² − 2s³`` (s = 0 at the lead's outer end, 1 at the body): the
  weight and its first derivative are continuous (C¹) everywhere;
* **blend** — the output is ``Σ w_i x_i / Σ w_i``; every time belongs to exactly one
  body, so ``Σ w_i ≥ 1``;
* **pauses** — a pause slot is the neutral physeme (every channel 0: activations,
  jaw, head velocities), any length, with leads like any other slot.

Channels blended together, all with the same weights: muscle activations, jaw
parameters and the head's linear and angular velocity (:meth:`Physeme.signal`).
Signals are read by linear interpolation between a physeme's samples. The evaluation
is batched in torch: every slot's window of output samples is one row of a
(slots, window) batch, scattered into the output with ``index_add``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import torch

from physeme.align.phones import Phone, PhoneTimeline
from physeme.physemes.physeme import FRAME_EPS, JAW_PARAMETERS, Physeme

#: Channels after the muscles in a physeme's signal: jaw (3), linear (3), angular (3).
EXTRA_CHANNELS = JAW_PARAMETERS + 3 + 3


@dataclasses.dataclass(frozen=True)
class ArrangeOptions:
    """How physemes are placed and blended.

    Attributes:
        rate_hz: Output samples per second.
        lead_clamp_fraction: A lead may overlap at most this share of the neighbouring
            slot's length.
    """

    rate_hz: float = 120.0
    lead_clamp_fraction: float = 0.2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not 0.0 <= self.lead_clamp_fraction <= 0.5:
            raise ValueError(
                f"lead_clamp_fraction must be in [0, 0.5], got {self.lead_clamp_fraction}"
            )


@dataclasses.dataclass(frozen=True, eq=False)
class Placement:
    """One slot's physeme on the target timeline (all times target seconds).

    Attributes:
        slot: Index of the interval in the timeline.
        phone: Its phone.
        physeme: The physeme; None for the neutral pause.
        start_s: Body start (the slot's start).
        end_s: Body end (the slot's end).
        scale: Target seconds per physeme second (1 for a pause).
        lead_in_s: Lead-in after scaling and clamping.
        lead_out_s: Lead-out after scaling and clamping.
    """

    slot: int
    phone: Phone
    physeme: Physeme | None
    start_s: float
    end_s: float
    scale: float
    lead_in_s: float
    lead_out_s: float

    @property
    def support_start_s(self) -> float:
        """Where its weight starts to rise from 0."""
        return self.start_s - self.lead_in_s

    @property
    def support_end_s(self) -> float:
        """Where its weight has fallen back to 0."""
        return self.end_s + self.lead_out_s


def place_one(
    timeline: PhoneTimeline, slot: int, physeme: Physeme | None, lead_clamp_fraction: float
) -> Placement:
    """Places ``physeme`` (None: the neutral pause) in slot ``slot`` of ``timeline``.

    Raises:
        ValueError: The physeme's label is not the slot's phone, or a pause slot was
            given a physeme, or a speech slot none.
    """
    interval = timeline[slot]
    previous = timeline[slot - 1].duration_s if slot > 0 else 0.0
    following = timeline[slot + 1].duration_s if slot + 1 < len(timeline) else 0.0
    if interval.phone.is_pause:
        if physeme is not None:
            raise ValueError(f"slot {slot} is a pause: it takes the neutral pause (None)")
        return Placement(
            slot=slot,
            phone=interval.phone,
            physeme=None,
            start_s=interval.start_s,
            end_s=interval.end_s,
            scale=1.0,
            lead_in_s=lead_clamp_fraction * previous,
            lead_out_s=lead_clamp_fraction * following,
        )
    if physeme is None:
        raise ValueError(f"slot {slot} ({interval.phone.value}) needs a physeme")
    if physeme.label is not interval.phone:
        raise ValueError(
            f"slot {slot} is {interval.phone.value}, the physeme is {physeme.label.value}"
        )
    scale = interval.duration_s / physeme.duration_s
    return Placement(
        slot=slot,
        phone=interval.phone,
        physeme=physeme,
        start_s=interval.start_s,
        end_s=interval.end_s,
        scale=scale,
        lead_in_s=min(physeme.lead_in_s * scale, lead_clamp_fraction * previous),
        lead_out_s=min(physeme.lead_out_s * scale, lead_clamp_fraction * following),
    )


def place(
    timeline: PhoneTimeline,
    choices: Sequence[Physeme | None],
    options: ArrangeOptions | None = None,
) -> tuple[Placement, ...]:
    """Places one physeme per slot (None for each pause slot); see :func:`place_one`."""
    options = options if options is not None else ArrangeOptions()
    if len(choices) != len(timeline):
        raise ValueError(f"{len(timeline)} slots but {len(choices)} choices")
    return tuple(
        place_one(timeline, i, choice, options.lead_clamp_fraction)
        for i, choice in enumerate(choices)
    )


def smoothstep(s: torch.Tensor) -> torch.Tensor:
    """``3s² − 2s³`` of ``s`` clamped to [0, 1]: 0 → 0, 1 → 1, zero slope at both ends."""
    c = s.clamp(0.0, 1.0)
    return c * c * (3.0 - 2.0 * c)


def placement_weights(
    start_s: torch.Tensor,
    end_s: torch.Tensor,
    lead_in_s: torch.Tensor,
    lead_out_s: torch.Tensor,
    times_s: torch.Tensor,
) -> torch.Tensor:
    """Blend weights of placements at times (batched).

    Args:
        start_s, end_s, lead_in_s, lead_out_s: (P,) float64 body and (clamped) leads,
            target seconds.
        times_s: (P, T) or (T,) float64 target times.

    Returns:
        (P, T) float64 weights in [0, 1]: 1 on ``[start, end]``, smoothstep over the
        leads, 0 outside.
    """
    if times_s.ndim == 1:
        times_s = times_s.expand(start_s.shape[0], -1)
    start, end = start_s[:, None], end_s[:, None]
    lead_in, lead_out = lead_in_s[:, None], lead_out_s[:, None]
    tiny = torch.finfo(times_s.dtype).tiny
    rise = smoothstep((times_s - (start - lead_in)) / lead_in.clamp_min(tiny))
    fall = smoothstep(((end + lead_out) - times_s) / lead_out.clamp_min(tiny))
    rise = torch.where(lead_in > 0, rise, torch.zeros_like(rise))
    fall = torch.where(lead_out > 0, fall, torch.zeros_like(fall))
    body = (times_s >= start) & (times_s <= end)
    return torch.where(body, torch.ones_like(times_s), torch.where(times_s < start, rise, fall))


class SignalBank:
    """Physemes' signals, padded into one batch, evaluated at target times.

    A None entry is the neutral pause (all channels 0). Row p is read at target time t
    as ``signal_p(t0_p + (t − start_p) / scale_p)`` by linear interpolation, held
    constant beyond the first and last samples.

    Args:
        placements: What to read and where it sits.
        channels: Channels per sample (muscles + :data:`EXTRA_CHANNELS`).
    """

    def __init__(self, placements: Sequence[Placement], channels: int) -> None:
        count = len(placements)
        lengths = [1 if p.physeme is None else p.physeme.sample_count for p in placements]
        self.channels = channels
        self.signals = torch.zeros((count, max(lengths, default=1), channels), dtype=torch.float32)
        self.lengths = torch.tensor(lengths, dtype=torch.int64)
        # Fractional sample index = offset + slope · t (t in target seconds).
        offsets, slopes = [], []
        for row, placement in enumerate(placements):
            physeme = placement.physeme
            if physeme is None:
                offsets.append(0.0)
                slopes.append(0.0)
                continue
            signal = torch.from_numpy(physeme.signal())
            if signal.shape[1] != channels:
                raise ValueError(
                    f"slot {placement.slot}: physeme has {signal.shape[1] - EXTRA_CHANNELS} "
                    f"muscles, expected {channels - EXTRA_CHANNELS}"
                )
            self.signals[row, : signal.shape[0]] = signal
            rate = physeme.rate_hz
            slope = rate / placement.scale
            offsets.append(physeme.t0_s * rate - physeme.start_frame - slope * placement.start_s)
            slopes.append(slope)
        self.offsets = torch.tensor(offsets, dtype=torch.float64)
        self.slopes = torch.tensor(slopes, dtype=torch.float64)

    def at(self, times_s: torch.Tensor) -> torch.Tensor:
        """Signals at target times.

        Args:
            times_s: (P, T) float64, row p read from physeme p.

        Returns:
            (P, T, channels) float32.
        """
        position = self.offsets[:, None] + self.slopes[:, None] * times_s
        last = (self.lengths - 1).to(torch.float64)[:, None]
        position = torch.minimum(position.clamp_min(0.0), last)
        below = position.floor().to(torch.int64)
        above = torch.minimum(below + 1, (self.lengths - 1)[:, None])
        frac = (position - below.to(torch.float64)).to(torch.float32)[..., None]
        channels = self.channels
        low = torch.gather(self.signals, 1, below[..., None].expand(-1, -1, channels))
        high = torch.gather(self.signals, 1, above[..., None].expand(-1, -1, channels))
        return low + (high - low) * frac


@dataclasses.dataclass(frozen=True, eq=False)
class BlendedSignal:
    """The arrangement's output, sampled at ``rate_hz`` from the timeline's start.

    Attributes:
        times_s: (N,) float64 sample times, target seconds (``start + n / rate``).
        activations: (N, muscles) float32 blended muscle activations.
        jaw: (N, 3) float32 blended jaw parameters.
        head_linear_velocity: (N, 3) float32, m/s, head frame.
        head_angular_velocity: (N, 3) float32, rad/s, head frame.
        placements: One per slot.
        rate_hz: Samples per second.
    """

    times_s: torch.Tensor
    activations: torch.Tensor
    jaw: torch.Tensor
    head_linear_velocity: torch.Tensor
    head_angular_velocity: torch.Tensor
    placements: tuple[Placement, ...]
    rate_hz: float

    def weights(self) -> torch.Tensor:
        """(slots, N) float64 blend weights of each slot at the sample times (dense)."""
        return _weights_of(self.placements, self.times_s)


def _weights_of(placements: Sequence[Placement], times_s: torch.Tensor) -> torch.Tensor:
    def column(name: str) -> torch.Tensor:
        return torch.tensor([getattr(p, name) for p in placements], dtype=torch.float64)

    return placement_weights(
        column("start_s"), column("end_s"), column("lead_in_s"), column("lead_out_s"), times_s
    )


def sample_times(timeline: PhoneTimeline, rate_hz: float) -> torch.Tensor:
    """(N,) float64 ``start + n / rate`` for every n with ``start + n / rate < end``."""
    count = max(1, math.ceil(timeline.duration_s * rate_hz - FRAME_EPS))
    return timeline.start_s + torch.arange(count, dtype=torch.float64) / rate_hz


def arrange(
    timeline: PhoneTimeline,
    choices: Sequence[Physeme | None],
    options: ArrangeOptions | None = None,
    *,
    muscle_count: int | None = None,
) -> BlendedSignal:
    """Blends one physeme per slot into one signal (see the module docs).

    Args:
        timeline: The target phones.
        choices: One per slot: a physeme with the slot's label, None for a pause.
        options: Output rate and lead clamp.
        muscle_count: Muscles per sample; needed only when every slot is a pause.

    Returns:
        The blended signal at ``options.rate_hz``.

    Raises:
        ValueError: Wrong number of choices, a label mismatch, or mixed muscle counts.
    """
    options = options if options is not None else ArrangeOptions()
    placements = place(timeline, choices, options)
    muscles = {p.physeme.muscle_count for p in placements if p.physeme is not None}
    if muscle_count is not None:
        muscles.add(muscle_count)
    if len(muscles) != 1:
        raise ValueError(
            "give muscle_count for an all-pause timeline"
            if not muscles
            else f"physemes disagree on the muscle count: {sorted(muscles)}"
        )
    (muscle,) = muscles
    channels = muscle + EXTRA_CHANNELS
    rate = options.rate_hz
    times = sample_times(timeline, rate)
    count = times.shape[0]
    origin = timeline.start_s

    first = torch.tensor(
        [max(0, math.ceil((p.support_start_s - origin) * rate - FRAME_EPS)) for p in placements]
    )
    last = torch.tensor(
        [
            min(count - 1, math.floor((p.support_end_s - origin) * rate + FRAME_EPS))
            for p in placements
        ]
    )
    window = int((last - first).max().item()) + 1
    index = first[:, None] + torch.arange(window)[None, :]
    valid = index <= last[:, None]
    index = torch.where(valid, index, torch.zeros_like(index))
    at = origin + index.to(torch.float64) / rate

    weights = _weights_of(placements, at) * valid
    values = SignalBank(placements, channels).at(at)
    numerator = torch.zeros((count, channels), dtype=torch.float64)
    denominator = torch.zeros(count, dtype=torch.float64)
    flat = index.reshape(-1)
    numerator.index_add_(
        0, flat, (weights[..., None] * values.to(torch.float64)).reshape(-1, channels)
    )
    denominator.index_add_(0, flat, weights.reshape(-1))
    blended = (numerator / denominator.clamp_min(1e-12)[:, None]).to(torch.float32)
    return BlendedSignal(
        times_s=times,
        activations=blended[:, :muscle].contiguous(),
        jaw=blended[:, muscle : muscle + 3].contiguous(),
        head_linear_velocity=blended[:, muscle + 3 : muscle + 6].contiguous(),
        head_angular_velocity=blended[:, muscle + 6 :].contiguous(),
        placements=placements,
        rate_hz=rate,
    )
