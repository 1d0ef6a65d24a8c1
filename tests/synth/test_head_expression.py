"""Head motion (blended velocities, integrated) and expression blending."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from physeme.physemes import extract_physemes, so3_exp
from physeme.physemes.synthetic import SyntheticMotion, synthetic_take
from physeme.synth import ArrangeOptions, add_expression, arrange, head_poses

if "synth_helpers" not in sys.modules:
    _spec = importlib.util.spec_from_file_location(
        "synth_helpers", Path(__file__).with_name("helpers.py")
    )
    assert _spec is not None and _spec.loader is not None
    sys.modules["synth_helpers"] = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(sys.modules["synth_helpers"])
helpers = sys.modules["synth_helpers"]


def test_a_take_rearranged_from_its_own_physemes_comes_back_exactly() -> None:
    # Every overlap blends copies of the same captured samples, and integration is the
    # exact inverse of the velocities: activations and head poses are reproduced.
    phones = [("s", 0.15), ("iy", 0.2), ("p", 0.1), ("ih", 0.15), ("ng", 0.2)]
    motion = SyntheticMotion(
        angular_velocity=(0.4, -0.3, 0.2), linear_velocity=(0.05, 0, 0.02)
    )
    take, timeline = synthetic_take("seeping", phones, rate_hz=120.0, motion=motion)
    physemes = extract_physemes(take, timeline).physemes
    blended = arrange(timeline, physemes, ArrangeOptions(rate_hz=120.0))
    frames = blended.activations.shape[0]
    assert frames == take.frame_count
    np.testing.assert_allclose(blended.activations.numpy(), take.activations, atol=1e-6)
    np.testing.assert_allclose(blended.jaw.numpy(), take.jaw, atol=1e-6)
    assert take.head_poses is not None
    poses = head_poses(blended, torch.from_numpy(take.head_poses[0]))
    np.testing.assert_allclose(poses.numpy(), take.head_poses, atol=1e-6)


def test_blended_velocities_are_integrated_not_poses_interpolated() -> None:
    omega = (0.0, 0.0, 2.0)
    target = helpers.timeline(("aa", 0.2), ("m", 0.2))
    spin = helpers.make_physeme("aa", 0.2, angular=omega)
    still = helpers.make_physeme("m", 0.2)
    blended = arrange(target, [spin, still], ArrangeOptions(rate_hz=500.0))
    poses = head_poses(blended)
    # The yaw angle is the integral of the blended yaw rate (never an interpolated pose).
    rate = blended.head_angular_velocity[:, 2].double()
    integral = torch.cat(
        (torch.zeros(1, dtype=torch.float64), torch.cumsum(rate, 0)[:-1] / 500.0)
    )
    yaw = torch.atan2(poses[:, 1, 0], poses[:, 0, 0])
    torch.testing.assert_close(yaw, integral, atol=1e-6, rtol=0)
    # Full speed during the spinning body, at rest during the still body.
    times = blended.times_s
    assert float(rate[times < 0.2 - 0.04].min()) == pytest.approx(2.0)
    assert float(rate[times > 0.2 + 0.04].abs().max()) == 0.0
    # Rotations stay rotations.
    r = poses[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64)
    assert float((r @ r.transpose(1, 2) - eye).abs().max()) < 1e-9


def test_a_constant_spin_integrates_to_the_exact_rotation() -> None:
    omega = torch.tensor([0.3, 0.1, -0.2])
    target = helpers.timeline(("aa", 0.3))
    blended = arrange(
        target, [helpers.make_physeme("aa", 0.3, angular=tuple(omega.tolist()))]
    )
    poses = head_poses(blended)
    expected = so3_exp(blended.times_s[:, None] * omega.double()[None, :])
    torch.testing.assert_close(poses[:, :3, :3], expected, atol=1e-6, rtol=0)


def test_expression_adds_and_clamps() -> None:
    speech = torch.tensor([[0.1, 0.5, 0.9], [0.0, 0.2, 0.95]])
    smile = torch.tensor([0.3, -0.4, 0.2])
    out = add_expression(speech, smile)
    torch.testing.assert_close(out, torch.tensor([[0.4, 0.1, 1.0], [0.3, 0.0, 1.0]]))
    faded = add_expression(speech, smile, torch.tensor([0.0, 1.0]))
    torch.testing.assert_close(faded[0], speech[0])
    signal = add_expression(speech, torch.full((2, 3), -1.0))
    assert not signal.any()
    with pytest.raises(ValueError, match="expression"):
        add_expression(speech, torch.zeros(4))
    with pytest.raises(ValueError, match="gain"):
        add_expression(speech, smile, torch.ones(3))


def test_expression_clamps_to_each_muscles_range() -> None:
    """A muscle with a resting tone t may relax to −t and contract to 1 − t."""
    speech = torch.tensor([[0.1, 0.5, 0.9], [0.0, 0.2, 0.95]])
    relax = torch.tensor([-0.3, -0.4, 0.2])
    tone = torch.tensor([0.2, 0.0, 0.1])
    out = add_expression(speech, relax, lower=-tone, upper=1.0 - tone)
    torch.testing.assert_close(out, torch.tensor([[-0.2, 0.1, 0.9], [-0.2, 0.0, 0.9]]))
    with pytest.raises(ValueError, match="lower and upper"):
        add_expression(speech, relax, lower=torch.zeros(2), upper=torch.ones(3))
