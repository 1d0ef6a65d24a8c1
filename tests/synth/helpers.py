"""Physemes made to order for the synthesis tests (imported by the tests of this folder)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from physeme.align import Phone, PhoneInterval, PhoneTimeline
from physeme.physemes import Physeme, TakeSignals
from physeme.physemes.synthetic import synthetic_take


def make_physeme(
    label: Phone | str,
    duration_s: float,
    *,
    lead_in_s: float = 0.1,
    lead_out_s: float = 0.1,
    rate_hz: float = 200.0,
    muscles: int = 4,
    value: Callable[[np.ndarray], np.ndarray] | float = 0.5,
    angular: tuple[float, float, float] = (0.0, 0.0, 0.0),
    take: str = "synthetic",
) -> Physeme:
    """A physeme whose body is [1, 1 + duration) s of a take, with ``value(τ)`` as signal.

    ``value`` maps (samples,) times relative to the body start (s) to (samples, muscles)
    activations; a float is a constant.
    """
    t0 = 1.0
    first = math.floor((t0 - lead_in_s) * rate_hz)
    last = math.ceil((t0 + duration_s + lead_out_s) * rate_hz)
    frames = np.arange(first, last + 1)
    tau = frames / rate_hz - t0
    if callable(value):
        activations = np.asarray(value(tau), dtype=np.float32).reshape(
            len(frames), muscles
        )
    else:
        activations = np.full((len(frames), muscles), value, dtype=np.float32)
    zeros = np.zeros((len(frames), 3), dtype=np.float32)
    return Physeme(
        label=Phone(label),
        left=None,
        right=None,
        take=take,
        rate_hz=rate_hz,
        start_frame=int(first),
        t0_s=t0,
        t1_s=t0 + duration_s,
        lead_in_s=lead_in_s,
        lead_out_s=lead_out_s,
        activations=activations,
        jaw=zeros.copy(),
        head_linear_velocity=zeros.copy(),
        head_angular_velocity=np.tile(
            np.asarray(angular, dtype=np.float32), (len(frames), 1)
        ),
        has_head_motion=True,
        quality=1.0,
        residual_rms_mm=0.5,
        residual_max_mm=0.5,
        failed_fraction=0.0,
    )


def timeline(*phones: tuple[str, float]) -> PhoneTimeline:
    """A timeline from (phone, duration) pairs starting at 0."""
    intervals, start = [], 0.0
    for phone, duration in phones:
        intervals.append(
            PhoneInterval(phone=Phone(phone), start_s=start, end_s=start + duration)
        )
        start += duration
    return PhoneTimeline(tuple(intervals))


#: The takes the library is cut from: (name, phones with durations in s).
LIBRARY_TAKES: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = (
    (
        "take_map",
        (("pau", 0.15), ("m", 0.09), ("ae", 0.14), ("p", 0.08), ("pau", 0.15)),
    ),
    (
        "take_mop",
        (("pau", 0.15), ("m", 0.11), ("aa", 0.16), ("p", 0.10), ("pau", 0.15)),
    ),
    (
        "take_pam",
        (("pau", 0.15), ("p", 0.08), ("ae", 0.12), ("m", 0.10), ("pau", 0.15)),
    ),
)


def library_takes(
    muscles: int = 2, scale: float = 0.5
) -> list[tuple[TakeSignals, PhoneTimeline]]:
    """The synthetic takes (signals, timeline), activations scaled to ``scale``."""
    out = []
    for seed, (name, phones) in enumerate(LIBRARY_TAKES):
        signals, timeline = synthetic_take(name, phones, muscles=muscles, seed=seed)
        signals = dataclasses.replace(signals, activations=signals.activations * scale)
        out.append((signals, timeline))
    return out


#: "pam" as none of the library takes says it: p, aa and m from different takes.
TARGET = timeline(("pau", 0.12), ("p", 0.09), ("aa", 0.15), ("m", 0.1), ("pau", 0.12))
