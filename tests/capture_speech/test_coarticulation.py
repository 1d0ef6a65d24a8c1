"""Cohen–Massaro blending: bounded, continuous, symmetric, closures reached, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
from physeme.align.phones import Phone, PhoneInterval, PhoneTimeline
from physeme.capture.speech.coarticulation import (
    FRAME_RATE_HZ,
    Variation,
    coarticulate,
    frame_times,
)
from physeme.capture.speech.corpus import speech_corpus
from physeme.capture.speech.generate import SpeechTake, take_signals
from physeme.capture.speech.targets import target_arrays

BILABIALS = (Phone.P, Phone.B, Phone.M)
MARGINAL = ("orbicularis_oris_marginal_upper_l", "orbicularis_oris_marginal_lower_l")


def _timeline(*spans: tuple[str, float]) -> PhoneTimeline:
    """Phones with durations (seconds), back to back from 0."""
    out, t = [], 0.0
    for phone, duration in spans:
        out.append(PhoneInterval(phone=Phone(phone), start_s=t, end_s=t + duration))
        t += duration
    return PhoneTimeline(tuple(out))


def _column(name: str) -> int:
    return target_arrays().channels.index(name)


def test_frame_times() -> None:
    times = frame_times(0.5)
    assert len(times) == 60 and times[-1] < 0.5
    assert len(frame_times(0.501)) == 61
    assert np.allclose(np.diff(times), 1 / FRAME_RATE_HZ)


def test_signals_are_bounded_and_continuous() -> None:
    timeline = _timeline(
        ("pau", 0.2), ("m", 0.08), ("aa", 0.2), ("p", 0.05), ("uw", 0.2)
    )
    dense = np.linspace(0.0, timeline.end_s, 20001)
    out = coarticulate(timeline, dense, rng=np.random.default_rng(3))
    assert out.activations.shape == (len(dense), 39) and out.jaw.shape == (
        len(dense),
        3,
    )
    assert out.activations.min() >= 0.0 and out.activations.max() <= 1.0
    assert out.jaw[:, 0].min() >= 0.0 and out.jaw[:, 0].max() <= 15.0 * 1.1
    # continuity: steps over 37 µs stay tiny everywhere (no jumps at phone boundaries)
    assert np.abs(np.diff(out.activations, axis=0)).max() < 0.01
    assert np.abs(np.diff(out.jaw, axis=0)).max() < 0.05


def test_bilabial_closure_reaches_its_target_at_the_centre() -> None:
    timeline = _timeline(
        ("pau", 0.2),
        ("aa", 0.15),
        ("b", 0.04),
        ("iy", 0.15),
        ("m", 0.05),
        ("aa", 0.2),
        ("pau", 0.2),
    )
    for seed in range(5):
        out = coarticulate(timeline, [0.0], rng=np.random.default_rng(seed))
        at_centres = coarticulate(
            timeline, out.centres_s, rng=np.random.default_rng(seed)
        )
        for index, phone in enumerate(timeline.phones):
            if phone in BILABIALS:
                for name in MARGINAL:
                    column = _column(name)
                    target = at_centres.segment_targets[index, column]
                    assert at_centres.activations[index, column] >= 0.8 * target


def test_bilabial_closure_in_every_generated_take(demo_takes: list[SpeechTake]) -> None:
    """At each p/b/m centre of every demo take, the generated signal (as generated, with
    its variation) has marginal orbicularis ≥ 0.8 × that occurrence's target."""
    corpus = {take.name: take for take in speech_corpus("demo").takes}
    checked = 0
    for take in demo_takes:
        at_frames = take_signals(corpus[take.name], take.timeline, 0, take.times_s())
        assert np.array_equal(
            at_frames.activations, take.activations
        )  # the same signal
        centres = at_frames.centres_s
        at_centres = take_signals(corpus[take.name], take.timeline, 0, centres)
        for index, phone in enumerate(take.timeline.phones):
            if phone not in BILABIALS:
                continue
            for name in MARGINAL:
                column = _column(name)
                target = at_centres.segment_targets[index, column]
                assert target >= 0.5
                assert at_centres.activations[index, column] >= 0.8 * target, (
                    take.name,
                    phone,
                )
            checked += 1
    assert checked >= 25  # p b m occurrences in the demo corpus


def test_left_and_right_are_the_same() -> None:
    timeline = _timeline(
        ("pau", 0.2), ("w", 0.08), ("iy", 0.2), ("sh", 0.1), ("pau", 0.2)
    )
    out = coarticulate(
        timeline, frame_times(timeline.end_s), rng=np.random.default_rng(1)
    )
    names = out.muscle_names
    for column, name in enumerate(names):
        if name.endswith("_l"):
            right = names.index(name[:-2] + "_r")
            assert np.array_equal(
                out.activations[:, column], out.activations[:, right]
            ), name
    assert np.array_equal(out.jaw[:, 1], out.jaw[:, 2])


def test_pauses_rest_at_neutral_and_speech_moves() -> None:
    timeline = _timeline(("pau", 0.5), ("aa", 0.2), ("pau", 0.5))
    out = coarticulate(timeline, [0.0, 0.6, 1.2 - 1e-3])
    assert np.abs(out.activations[[0, 2]]).max() < 1e-3
    assert np.abs(out.jaw[[0, 2]]).max() < 0.02
    assert out.jaw[1, 0] > 12.0


def test_rounding_anticipates_over_a_consonant() -> None:
    """The s of "soo" is more rounded than the s of "see" (coarticulation)."""
    column = _column("orbicularis_oris_peripheral_upper_l")
    rounded = coarticulate(_timeline(("pau", 0.2), ("s", 0.1), ("uw", 0.25)), [0.25])
    spread = coarticulate(_timeline(("pau", 0.2), ("s", 0.1), ("iy", 0.25)), [0.25])
    assert rounded.activations[0, column] > spread.activations[0, column] + 0.1


def test_variation_is_deterministic_per_seed_and_small() -> None:
    timeline = _timeline(("pau", 0.2), ("b", 0.05), ("aa", 0.2), ("pau", 0.2))
    times = frame_times(timeline.end_s)
    first = coarticulate(timeline, times, rng=np.random.default_rng(7))
    again = coarticulate(timeline, times, rng=np.random.default_rng(7))
    other = coarticulate(timeline, times, rng=np.random.default_rng(8))
    nominal = coarticulate(timeline, times)
    assert np.array_equal(first.activations, again.activations)
    assert np.array_equal(first.jaw, again.jaw)
    assert not np.array_equal(first.activations, other.activations)
    assert np.abs(first.activations - nominal.activations).max() < 0.15
    none = coarticulate(
        timeline, times, rng=np.random.default_rng(7), variation=Variation(0, 0)
    )
    assert np.allclose(none.activations, nominal.activations)
    with pytest.raises(ValueError, match="variation"):
        Variation(gain=1.5)
