"""SO(3) maps and head velocities: exact round trips, every angle, unknown poses."""

from __future__ import annotations

import math

import pytest
import torch
from physeme.physemes import head_velocities, integrate_velocities, so3_exp, so3_log


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.5, 2.0, math.pi - 1e-6, math.pi])
def test_log_inverts_exp_at_every_angle(angle: float) -> None:
    axes = torch.randn(
        64, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)
    )
    axes = axes / axes.norm(dim=1, keepdim=True)
    omega = axes * angle
    back = so3_log(so3_exp(omega))
    if angle == math.pi:  # the axis sign is ambiguous at π
        same = torch.minimum((back - omega).abs().amax(1), (back + omega).abs().amax(1))
        assert float(same.max()) < 1e-7
    else:
        assert float((back - omega).abs().max()) < 1e-7
    rotation = so3_exp(omega)
    eye = torch.eye(3, dtype=torch.float64)
    assert float((rotation @ rotation.transpose(1, 2) - eye).abs().max()) < 1e-12
    assert float((torch.linalg.det(rotation) - 1).abs().max()) < 1e-12


def _random_motion(frames: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    steps = so3_exp(0.05 * torch.randn(frames, 3, dtype=torch.float64, generator=g))
    poses = torch.zeros(frames, 4, 4, dtype=torch.float64)
    rotation = so3_exp(torch.randn(3, dtype=torch.float64, generator=g))
    position = torch.randn(3, dtype=torch.float64, generator=g)
    for f in range(frames):
        poses[f, :3, :3] = rotation
        poses[f, :3, 3] = position
        poses[f, 3, 3] = 1.0
        rotation = rotation @ steps[f]
        position = position + 0.01 * torch.randn(3, dtype=torch.float64, generator=g)
    return poses


def test_integrating_the_velocities_gives_the_poses_back() -> None:
    poses = _random_motion(200, seed=3)
    linear, angular = head_velocities(poses, 120.0)
    back = integrate_velocities(linear, angular, 120.0, poses[0])
    assert float((back - poses).abs().max()) < 1e-10


def test_unknown_poses_count_as_rest_and_short_takes_are_still() -> None:
    poses = _random_motion(10, seed=4)
    poses[4] = float("nan")
    linear, angular = head_velocities(poses, 100.0)
    assert torch.isfinite(linear).all() and torch.isfinite(angular).all()
    assert not linear[3:5].any() and not angular[3:5].any()
    assert linear[2].any()
    one_linear, one_angular = head_velocities(poses[:1], 100.0)
    assert not one_linear.any() and not one_angular.any()
