"""Physeme extraction on synthetic takes with known phone timings and a known head motion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from physeme.align import Phone, PhoneInterval, PhoneTimeline
from physeme.jobs import FrameStatus
from physeme.physemes import (
    ExtractOptions,
    PhysemeInputError,
    TakeSignals,
    extract_physemes,
    so3_exp,
)
from physeme.physemes.synthetic import SyntheticMotion, synthetic_take

RATE = 120.0
# Durations in whole frames at 120 Hz: 24, 12, 36, 6, 30 frames.
PHONES = [("pau", 0.2), ("p", 0.1), ("aa", 0.3), ("t", 0.05), ("pau", 0.25)]


def _take(**kwargs: object) -> tuple[TakeSignals, PhoneTimeline]:
    return synthetic_take("take-1", PHONES, rate_hz=RATE, **kwargs)  # type: ignore[arg-type]


def test_one_physeme_per_phone_with_the_right_contexts() -> None:
    take, timeline = _take()
    physemes = extract_physemes(take, timeline).physemes
    assert [p.label for p in physemes] == [Phone(p) for p, _ in PHONES]
    assert [p.left for p in physemes] == [None, Phone.PAU, Phone.P, Phone.AA, Phone.T]
    assert [p.right for p in physemes] == [Phone.P, Phone.AA, Phone.T, Phone.PAU, None]
    assert all(p.take == "take-1" for p in physemes)


def test_bodies_are_exactly_the_phone_frames() -> None:
    take, timeline = _take()
    for physeme, interval in zip(
        extract_physemes(take, timeline).physemes, timeline.intervals, strict=True
    ):
        first, last = round(interval.start_s * RATE), round(interval.end_s * RATE)
        start, end = physeme.body_samples
        assert (physeme.t0_s, physeme.t1_s) == (interval.start_s, interval.end_s)
        assert physeme.start_frame + start == first
        assert end - start == min(last, take.frame_count) - first
        np.testing.assert_array_equal(
            physeme.activations[start:end],
            take.activations[first : physeme.start_frame + end],
        )
        times = physeme.sample_times_s()
        assert times[0] <= physeme.span_start_s + 1e-12
        assert (
            times[-1] >= min(physeme.span_end_s, (take.frame_count - 1) / RATE) - 1e-12
        )


def test_leads_are_the_neighbours_bodies_up_to_the_maximum() -> None:
    take, timeline = _take()
    long_leads = extract_physemes(
        take, timeline, ExtractOptions(max_lead_s=1.0)
    ).physemes
    durations = [d for _, d in PHONES]
    assert long_leads[0].lead_in_s == 0.0  # nothing before the take's first phone
    for i in range(1, len(PHONES)):
        assert long_leads[i].lead_in_s == pytest.approx(durations[i - 1])
    for i in range(len(PHONES) - 2):
        assert long_leads[i].lead_out_s == pytest.approx(durations[i + 1])
    assert long_leads[-1].lead_out_s == 0.0
    # The last speech phone's lead-out stops at the last frame.
    last_frame_time = (take.frame_count - 1) / RATE
    assert long_leads[-2].span_end_s == pytest.approx(min(0.9, last_frame_time))

    clamped = extract_physemes(take, timeline, ExtractOptions(max_lead_s=0.08)).physemes
    assert clamped[1].lead_in_s == pytest.approx(0.08)
    assert clamped[1].lead_out_s == pytest.approx(0.08)
    assert clamped[3].lead_in_s == pytest.approx(0.08)
    assert clamped[2].lead_out_s == pytest.approx(
        0.05
    )  # "t" is shorter than the maximum
    # Span [0.12, 0.38] s = frames 14.4 .. 45.6: the samples reach out to frames 14 and 46.
    assert (clamped[1].start_frame, clamped[1].sample_count) == (14, 46 - 14 + 1)


def test_head_velocities_of_a_known_rigid_motion_are_exact() -> None:
    omega = np.array([0.3, -0.2, 0.5])
    velocity = np.array([0.02, -0.01, 0.03])
    motion = SyntheticMotion(
        angular_velocity=tuple(omega), linear_velocity=tuple(velocity)
    )  # type: ignore[arg-type]
    take, timeline = _take(motion=motion)
    for physeme in extract_physemes(take, timeline).physemes:
        # A rotation about a fixed axis has the same angular velocity in the body frame.
        np.testing.assert_allclose(
            physeme.head_angular_velocity,
            omega[None].repeat(physeme.sample_count, 0),
            atol=1e-6,
        )
        frames = physeme.start_frame + np.arange(physeme.sample_count)
        rotations = so3_exp(
            torch.from_numpy(frames / RATE)[:, None] * torch.tensor(omega)
        ).numpy()
        expected = np.einsum("fji,j->fi", rotations, velocity)  # Rᵀ v: the head's frame
        last = take.frame_count - 1
        # The last frame of the take repeats the one before.
        expected[frames == last] = np.einsum(
            "ji,j->i",
            so3_exp(torch.tensor(omega) * ((last - 1) / RATE)).numpy(),
            velocity,
        )
        np.testing.assert_allclose(physeme.head_linear_velocity, expected, atol=1e-6)
        assert physeme.has_head_motion


def test_a_take_without_head_poses_is_at_rest() -> None:
    take, timeline = _take()
    still = dataclasses.replace(take, head_poses=None)
    for physeme in extract_physemes(still, timeline).physemes:
        assert not physeme.has_head_motion
        assert not physeme.head_linear_velocity.any()
        assert not physeme.head_angular_velocity.any()


def test_quality_falls_with_residuals_and_failed_frames() -> None:
    take, timeline = _take(residual_mm=1.0)
    status = list(take.status or ())
    rms = np.array(take.marker_rms_mm)
    for f in range(40, 44):  # inside the "aa" body (frames 36..71)
        status[f] = FrameStatus.FAILED
        rms[f] = np.nan
    rms[50] = 3.0
    bad = dataclasses.replace(take, status=tuple(status), marker_rms_mm=rms)
    options = ExtractOptions(max_lead_s=0.0, residual_reference_mm=1.0)
    physemes = extract_physemes(bad, timeline, options).physemes
    aa = physemes[2]
    span = aa.sample_count
    assert aa.failed_fraction == pytest.approx(4 / span)
    usable = np.array([1.0] * (span - 5) + [3.0])
    expected_rms = float(np.sqrt(np.mean(usable**2)))
    assert aa.residual_rms_mm == pytest.approx(expected_rms)
    assert aa.residual_max_mm == pytest.approx(3.0)
    assert aa.quality == pytest.approx((1 - 4 / span) / (1 + expected_rms))
    assert physemes[0].quality == pytest.approx(0.5)
    assert aa.quality < physemes[0].quality


def test_pauses_can_be_left_out() -> None:
    take, timeline = _take()
    physemes = extract_physemes(
        take, timeline, ExtractOptions(include_pauses=False)
    ).physemes
    assert [p.label for p in physemes] == [Phone.P, Phone.AA, Phone.T]
    assert physemes[0].left is Phone.PAU  # the context is still the pause


def test_phones_beyond_the_signal_are_dropped() -> None:
    take, timeline = _take()
    longer = PhoneTimeline(
        (*timeline.intervals, PhoneInterval(phone=Phone.S, start_s=0.9, end_s=1.2))
    )
    result = extract_physemes(take, longer)
    assert [i.phone for i in result.dropped] == [Phone.S]
    assert len(result.physemes) == len(PHONES)
    assert result.physemes[-1].right is Phone.S


def test_bad_inputs_are_refused_with_the_take_named() -> None:
    take, _ = _take()
    with pytest.raises(PhysemeInputError, match="take-1: jaw"):
        dataclasses.replace(take, jaw=np.zeros((3, 3), np.float32))
    with pytest.raises(PhysemeInputError, match="rate_hz"):
        dataclasses.replace(take, rate_hz=0.0)
    with pytest.raises(ValueError, match="max_lead_s"):
        ExtractOptions(max_lead_s=-1.0)
