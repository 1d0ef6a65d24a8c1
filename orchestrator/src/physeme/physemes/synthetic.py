"""Synthetic takes with known phone timings: for tests, demos and benchmarks.

Each phone has a fixed target activation vector (drawn once from a seed); a take's
activations step from target to target at the phone boundaries and are smoothed by a
moving average, so neighbours coarticulate. The head turns slowly at a constant
angular velocity while drifting at a constant linear velocity (a known rigid motion).
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Sequence

import numpy as np
import torch

from physeme.align.phones import Phone, PhoneInterval, PhoneTimeline
from physeme.jobs.states import FrameStatus
from physeme.physemes.extract import TakeSignals
from physeme.physemes.rigid import so3_exp


@dataclasses.dataclass(frozen=True)
class SyntheticMotion:
    """The rigid head motion of a synthetic take (world frame, constant rates).

    Attributes:
        angular_velocity: (3,) rad/s, about a fixed world axis through the origin.
        linear_velocity: (3,) m/s of the head's origin.
    """

    angular_velocity: tuple[float, float, float] = (0.2, -0.1, 0.05)
    linear_velocity: tuple[float, float, float] = (0.01, 0.0, -0.005)


def phone_target(phone: Phone, muscles: int, seed: int = 0) -> np.ndarray:
    """(muscles,) float32 target activations of a phone (zeros for the pause)."""
    if phone.is_pause:
        return np.zeros(muscles, dtype=np.float32)
    rng = np.random.default_rng([seed, zlib.crc32(phone.value.encode())])
    return rng.uniform(0.05, 0.9, muscles).astype(np.float32)


def synthetic_take(
    name: str,
    phones: Sequence[tuple[Phone | str, float]],
    *,
    rate_hz: float = 120.0,
    muscles: int = 6,
    seed: int = 0,
    smoothing_frames: int = 5,
    motion: SyntheticMotion | None = None,
    residual_mm: float = 0.5,
    noise: float = 0.0,
) -> tuple[TakeSignals, PhoneTimeline]:
    """A take saying ``phones`` (phone, duration in s), from time 0.

    Args:
        name: The take's name.
        phones: The phones and their durations, seconds.
        rate_hz: Frames per second.
        muscles: Muscles per frame.
        seed: Seed of the phone targets and the noise.
        smoothing_frames: Width of the moving average (1: plain steps).
        motion: The head's rigid motion (default: :class:`SyntheticMotion`).
        residual_mm: Every frame's marker RMS, mm.
        noise: Standard deviation of Gaussian noise added to the activations.

    Returns:
        The take's signals and its timeline.
    """
    motion = motion if motion is not None else SyntheticMotion()
    intervals = []
    start = 0.0
    for phone, duration in phones:
        code = phone if isinstance(phone, Phone) else Phone(phone)
        intervals.append(PhoneInterval(phone=code, start_s=start, end_s=start + duration))
        start += duration
    timeline = PhoneTimeline(tuple(intervals))
    frames = max(2, int(np.ceil(timeline.end_s * rate_hz)))
    times = np.arange(frames) / rate_hz
    steps = np.zeros((frames, muscles), dtype=np.float64)
    for interval in timeline.intervals:
        inside = (times >= interval.start_s) & (times < interval.end_s)
        steps[inside] = phone_target(interval.phone, muscles, seed)
    if smoothing_frames > 1:
        kernel = np.ones(smoothing_frames) / smoothing_frames
        padded = np.pad(steps, ((smoothing_frames, smoothing_frames), (0, 0)), mode="edge")
        steps = np.stack(
            [np.convolve(padded[:, k], kernel, mode="same") for k in range(muscles)], axis=1
        )[smoothing_frames:-smoothing_frames]
    if noise > 0:
        steps = steps + np.random.default_rng(seed + 1).normal(0.0, noise, steps.shape)
    activations = np.clip(steps, 0.0, 1.0).astype(np.float32)
    jaw = np.stack(
        (0.2 * activations[:, 0], 0.001 * activations[:, -1], -0.001 * activations[:, -1]),
        axis=1,
    ).astype(np.float32)
    omega = torch.tensor(motion.angular_velocity, dtype=torch.float64)
    rotations = so3_exp(torch.from_numpy(times)[:, None] * omega[None, :]).numpy()
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = np.asarray(motion.linear_velocity)[None, :] * times[:, None]
    signals = TakeSignals(
        take=name,
        rate_hz=rate_hz,
        activations=activations,
        jaw=jaw,
        head_poses=poses,
        marker_rms_mm=np.full(frames, residual_mm),
        status=tuple(FrameStatus.CONVERGED for _ in range(frames)),
    )
    return signals, timeline
