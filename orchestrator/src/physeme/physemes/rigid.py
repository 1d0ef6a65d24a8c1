"""Rigid-motion helpers: the SO(3) log and exp maps and head velocities from poses.

Head poses are 4 × 4 homogeneous transforms ``[[R, p], [0, 1]]`` that map head
coordinates to world (capture-volume) coordinates, metres. Velocities are expressed in
the **head's own frame** (body-fixed): the linear velocity ``v = Rᵀ ṗ`` (m/s) and the
angular velocity ``ω`` with ``Ṙ = R [ω]×`` (rad/s). Body-frame velocities do not depend on
where the subject faced in a take, so physemes of different takes blend meaningfully.

The finite differences are forward differences over one frame, and the integrator of
:mod:`physeme.synth.head` is their exact inverse: integrating the velocities of a
captured motion at its own rate gives the captured poses back.
"""

from __future__ import annotations

import math

import torch

#: Below this angle (rad) the series expansions replace the closed forms.
_SMALL_ANGLE = 1e-6


def hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrices ``[ω]×``.

    Args:
        omega: (..., 3) vectors.

    Returns:
        (..., 3, 3) matrices with ``[ω]× x = ω × x``.
    """
    zero = torch.zeros_like(omega[..., 0])
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    rows = (
        torch.stack((zero, -z, y), dim=-1),
        torch.stack((z, zero, -x), dim=-1),
        torch.stack((-y, x, zero), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of rotation vectors (Rodrigues' formula).

    Args:
        omega: (..., 3) rotation vectors (axis × angle, rad), float32 or float64.

    Returns:
        (..., 3, 3) proper rotations, same dtype.
    """
    theta = torch.linalg.vector_norm(omega, dim=-1)[..., None, None]
    small = theta < _SMALL_ANGLE
    safe = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1.0 - theta**2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta**2 / 24.0, (1.0 - torch.cos(safe)) / safe**2)
    k = hat(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def so3_log(rotation: torch.Tensor) -> torch.Tensor:
    """Rotation vectors of rotation matrices (the inverse of :func:`so3_exp`).

    Accurate over the whole range of angles: near 0 by the antisymmetric part, beyond
    π/2 from the symmetric part (where the antisymmetric part loses precision), so an
    angle of π (up to the sign of the axis, which is then ambiguous) comes out right.

    Args:
        rotation: (..., 3, 3) proper rotations.

    Returns:
        (..., 3) rotation vectors with angle in [0, π], rad.
    """
    r = rotation
    # w = sin(θ) · axis.
    w = 0.5 * torch.stack(
        (r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]),
        dim=-1,
    )
    sin_theta = torch.linalg.vector_norm(w, dim=-1)
    cos_theta = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5).clamp(-1.0, 1.0)
    theta = torch.atan2(sin_theta, cos_theta)
    small = theta < _SMALL_ANGLE
    safe_sin = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    factor = torch.where(small, 1.0 + theta**2 / 6.0, theta / safe_sin)
    near_zero = w * factor[..., None]
    # Large angles: (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ; take its best-conditioned column.
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    b = 0.5 * (r + r.transpose(-1, -2)) - cos_theta[..., None, None] * eye
    column = torch.argmax(torch.diagonal(b, dim1=-2, dim2=-1), dim=-1)
    axis = torch.take_along_dim(b, column[..., None, None].expand(*b.shape[:-1], 1), dim=-1)
    axis = axis[..., 0]
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True).clamp_min(1e-300)
    sign = torch.where((axis * w).sum(dim=-1) < 0, -1.0, 1.0).to(r.dtype)
    far = axis * (sign * theta)[..., None]
    return torch.where((theta > math.pi / 2)[..., None], far, near_zero)


def head_velocities(poses: torch.Tensor, rate_hz: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Body-frame head velocities of a pose sequence, by forward differences.

    Frame f's velocity is the motion from frame f to f + 1:
    ``v_f = R_fᵀ (p_{f+1} − p_f) · rate`` and ``ω_f = log(R_fᵀ R_{f+1}) · rate``. The last
    frame repeats the one before (a single frame is at rest). Where a pose is unknown
    (NaN) the head is taken to be at rest over the frames that touch it.

    Args:
        poses: (frames, 4, 4) head → world transforms, metres; float64 recommended.
        rate_hz: Frames per second.

    Returns:
        ``(linear, angular)``: (frames, 3) each, same dtype as ``poses``; m/s and rad/s,
        in the head's frame.
    """
    frames = poses.shape[0]
    linear = torch.zeros((frames, 3), dtype=poses.dtype)
    angular = torch.zeros((frames, 3), dtype=poses.dtype)
    if frames < 2:
        return linear, angular
    rot = poses[:, :3, :3]
    pos = poses[:, :3, 3]
    r0t = rot[:-1].transpose(-1, -2)
    step_linear = (r0t @ (pos[1:] - pos[:-1])[..., None])[..., 0] * rate_hz
    step_angular = so3_log(r0t @ rot[1:]) * rate_hz
    known = torch.isfinite(poses[:-1]).all(dim=(-1, -2)) & torch.isfinite(poses[1:]).all(
        dim=(-1, -2)
    )
    linear[:-1] = torch.where(known[:, None], step_linear, torch.zeros_like(step_linear))
    angular[:-1] = torch.where(known[:, None], step_angular, torch.zeros_like(step_angular))
    linear[-1] = linear[-2]
    angular[-1] = angular[-2]
    return linear, angular


def integrate_velocities(
    linear: torch.Tensor,
    angular: torch.Tensor,
    rate_hz: float,
    initial_pose: torch.Tensor | None = None,
) -> torch.Tensor:
    """Head poses from body-frame velocities: the exact inverse of :func:`head_velocities`.

    ``R_{k+1} = R_k exp(ω_k / rate)``, ``p_{k+1} = p_k + R_k v_k / rate``: sample k's
    velocity is held over ``[k, k + 1)``. Poses are never interpolated.

    Args:
        linear: (samples, 3) linear velocity in the head frame, m/s.
        angular: (samples, 3) angular velocity in the head frame, rad/s.
        rate_hz: Samples per second.
        initial_pose: (4, 4) pose of sample 0 (default: identity).

    Returns:
        (samples, 4, 4) float64 head → world transforms, metres.
    """
    samples = linear.shape[0]
    dt = 1.0 / rate_hz
    lin = linear.to(torch.float64)
    steps = so3_exp(angular.to(torch.float64) * dt)
    start = (
        torch.eye(4, dtype=torch.float64)
        if initial_pose is None
        else initial_pose.to(torch.float64)
    )
    poses = torch.zeros((samples, 4, 4), dtype=torch.float64)
    poses[:, 3, 3] = 1.0
    if samples == 0:
        return poses
    rotation = start[:3, :3].clone()
    position = start[:3, 3].clone()
    for k in range(samples):
        poses[k, :3, :3] = rotation
        poses[k, :3, 3] = position
        position = position + rotation @ lin[k] * dt
        rotation = rotation @ steps[k]
    return poses
