"""Head motion of a synthesized sequence: blended velocities, integrated — never poses.

Interpolating head poses between physemes of different takes would jump within a
phone's few frames. Instead (the reference's §5.1) each physeme carries the head's
linear and angular velocity (body frame, see :mod:`physeme.physemes.rigid`),
arrangement blends them with the physemes' weights like any other channel, and the
poses follow by integrating forward in time.
"""

from __future__ import annotations

import torch

from physeme.physemes.rigid import integrate_velocities
from physeme.synth.arrange import BlendedSignal


def head_poses(blended: BlendedSignal, initial_pose: torch.Tensor | None = None) -> torch.Tensor:
    """Integrates a blended signal's head velocities into poses.

    Args:
        blended: From :func:`~physeme.synth.arrange.arrange`.
        initial_pose: (4, 4) head → world pose of the first sample (default: identity).

    Returns:
        (N, 4, 4) float64 head → world transforms, metres, one per sample.
    """
    return integrate_velocities(
        blended.head_linear_velocity,
        blended.head_angular_velocity,
        blended.rate_hz,
        initial_pose,
    )
