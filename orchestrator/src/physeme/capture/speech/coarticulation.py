"""Coarticulation: phone targets blended by Cohen–Massaro dominance into activation signals.

For a phone timeline, every interval i (pauses included) is a segment with a centre
t_i, a target T_i (its phone's, see :mod:`~physeme.capture.speech.targets`) and a
dominance per channel k (muscle or jaw parameter)::

    D_ik(t) = α_ik exp(−θ_i± |τ_i(t)|^c_i),   τ_i(t) = t − t_i,

with θ_i− (rise) before the centre and θ_i+ (decay) after it. The signal is the
dominance-weighted average of the targets, plus a neutral baseline of constant
dominance :data:`BASELINE_DOMINANCE` (target: the neutral face)::

    s_k(t) = (Σ_i D_ik(t) T_ik + ε N_k) / (Σ_i D_ik(t) + ε).

So s is a convex combination of targets: activations stay in [0, 1] and the jaw within
its targets' range; s is continuous (every D is); where a phone's α is large (the
closure muscles of ``p b m``) its target is reached at its centre. A pause is held for
its whole length: its dominance is flat (τ = 0) over the pause shrunk by
:data:`PAUSE_MARGIN_S` at each end, so the face rests in silence and leaves rest in
anticipation of speech.

**Variation.** A real speaker never says a word twice alike. With a generator, each
segment's target is scaled by a gain drawn per muscle group from
U(1 − gain, 1 + gain) (the same on both sides, so the face stays symmetric; clipped to
[0, 1] and to the jaw's range) and its dominance widths by a factor drawn from
U(1 − width, 1 + width). Pauses stay neutral.

Everything is batched in numpy: frames × segments × channels.
"""

from __future__ import annotations

import dataclasses
from typing import Final

import numpy as np
import numpy.typing as npt

from physeme.align.phones import Phone, PhoneTimeline
from physeme.capture.speech.targets import (
    GROUPS,
    JAW_CHANNELS,
    TargetArrays,
    channel_groups,
    target_arrays,
)

FRAME_RATE_HZ: Final = 120.0
"""Frame rate of the generated capture's signals, Hz (the reference capture's)."""

BASELINE_DOMINANCE: Final = 0.02
"""ε: the constant dominance of the neutral face under every signal."""

PAUSE_MARGIN_S: Final = 0.06
"""How far before its end (and after its start) a pause starts to let go, seconds."""

JAW_OPENING_RANGE_DEG: Final = (-2.0, 28.0)
"""The model's jaw opening range, degrees (``physeme.model.spec.Jaw``)."""

JAW_SLIDE_RANGE_MM: Final = (-1.0, 6.0)
"""The model's condyle slide range, mm."""


@dataclasses.dataclass(frozen=True)
class Variation:
    """How much repetitions of a word differ (see the module docs).

    Attributes:
        gain: Half-width of the uniform gain on each segment's targets, per group.
        width: Half-width of the uniform factor on each segment's dominance widths.
    """

    gain: float = 0.1
    width: float = 0.1

    def __post_init__(self) -> None:
        if not (0.0 <= self.gain < 1.0 and 0.0 <= self.width < 1.0):
            raise ValueError(f"variation must be in [0, 1), got {self}")


DEFAULT_VARIATION: Final = Variation()
"""The variation of the generated capture: ±10 % gains and widths."""


@dataclasses.dataclass(frozen=True, eq=False)
class Articulation:
    """Activation and jaw signals of one timeline.

    Attributes:
        times_s: #frames sample times, seconds.
        activations: #frames × #muscles, in [0, 1], float64.
        jaw: #frames × 3: opening (deg), left and right condyle slide (mm).
        muscle_names: Column names of ``activations``.
        centres_s: #segments centre of each timeline interval, seconds.
        segment_targets: #segments × (#muscles + 3): the targets used (after variation).
    """

    times_s: npt.NDArray[np.float64]
    activations: npt.NDArray[np.float64]
    jaw: npt.NDArray[np.float64]
    muscle_names: tuple[str, ...]
    centres_s: npt.NDArray[np.float64]
    segment_targets: npt.NDArray[np.float64]


def frame_times(duration_s: float, rate_hz: float = FRAME_RATE_HZ) -> npt.NDArray[np.float64]:
    """Frame times ``k / rate`` for ``k = 0 .. ceil(duration · rate) − 1``: every frame
    falls inside ``[0, duration_s)``.

    Args:
        duration_s: Length of the take, seconds (> 0).
        rate_hz: Frames per second.

    Returns:
        #frames times, seconds.
    """
    count = max(1, int(np.ceil(duration_s * rate_hz - 1e-9)))
    return np.arange(count, dtype=np.float64) / rate_hz


def coarticulate(
    timeline: PhoneTimeline,
    times_s: npt.ArrayLike,
    *,
    targets: TargetArrays | None = None,
    rng: np.random.Generator | None = None,
    variation: Variation = DEFAULT_VARIATION,
) -> Articulation:
    """Blends the timeline's targets into activation and jaw signals (see the module docs).

    Args:
        timeline: The phones in time.
        times_s: Times to evaluate, seconds (any shape flattened to #frames).
        targets: The target arrays; default :func:`~physeme.capture.speech.targets.target_arrays`.
        rng: Draws the repetition variation; ``None``: no variation (the nominal signals).
        variation: How large the variation is (used only with ``rng``).

    Returns:
        The signals at ``times_s``.
    """
    table = target_arrays() if targets is None else targets
    times = np.asarray(times_s, dtype=np.float64).reshape(-1)
    rows = np.array([table.row(interval.phone) for interval in timeline.intervals])
    starts = np.array([interval.start_s for interval in timeline.intervals])
    ends = np.array([interval.end_s for interval in timeline.intervals])
    centres = 0.5 * (starts + ends)
    pause = np.array([interval.phone.is_pause for interval in timeline.intervals])
    margin = np.minimum(PAUSE_MARGIN_S, 0.5 * (ends - starts))
    core_start = np.where(pause, starts + margin, centres)
    core_end = np.where(pause, ends - margin, centres)

    values = table.values[rows].copy()  # segments × channels
    theta_rise = table.theta_rise[rows].copy()
    theta_decay = table.theta_decay[rows].copy()
    exponent = table.exponent[rows]
    if rng is not None:
        groups = channel_groups(table.channels)
        gains = rng.uniform(1 - variation.gain, 1 + variation.gain, size=(len(rows), len(GROUPS)))
        widths = rng.uniform(1 - variation.width, 1 + variation.width, size=len(rows))
        speech = ~pause
        values[speech] *= gains[speech][:, groups]
        theta_rise[speech] *= widths[speech] ** -exponent[speech]
        theta_decay[speech] *= widths[speech] ** -exponent[speech]
    n_muscles = len(table.channels) - len(JAW_CHANNELS)
    values[:, :n_muscles] = np.clip(values[:, :n_muscles], 0.0, 1.0)
    values[:, n_muscles] = np.clip(values[:, n_muscles], *JAW_OPENING_RANGE_DEG)
    values[:, n_muscles + 1 :] = np.clip(values[:, n_muscles + 1 :], *JAW_SLIDE_RANGE_MM)

    before = core_start[None, :] - times[:, None]  # frames × segments, > 0 before the core
    after = times[:, None] - core_end[None, :]
    distance = np.maximum(np.maximum(before, after), 0.0)
    theta = np.where(before > 0.0, theta_rise[None, :], theta_decay[None, :])
    falloff = np.exp(-theta * distance ** exponent[None, :])  # frames × segments
    dominance = falloff[:, :, None] * table.magnitude[rows][None, :, :]  # f × s × channels
    neutral = table.values[table.row(Phone.PAU)]
    numerator = np.einsum("fsc,sc->fc", dominance, values) + BASELINE_DOMINANCE * neutral
    signal = numerator / (dominance.sum(axis=1) + BASELINE_DOMINANCE)
    return Articulation(
        times_s=times,
        activations=np.clip(signal[:, :n_muscles], 0.0, 1.0),
        jaw=signal[:, n_muscles:],
        muscle_names=table.channels[:n_muscles],
        centres_s=centres,
        segment_targets=values,
    )
