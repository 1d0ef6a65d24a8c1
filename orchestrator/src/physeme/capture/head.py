"""Head stabilization: remove the rigid motion of the head from a take.

The head's pose in each frame is estimated from markers that move rigidly with the
skull (forehead, nose bridge, temples) by a least-squares rigid fit (Kabsch/Umeyama
without scale, SVD, proper rotation). Every marker is then mapped into the head frame
(the rigid markers' reference configuration), which is what the inverse solver fits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from physeme.capture.errors import CaptureError
from physeme.capture.take import MarkerTake

#: Rigid markers needed in a frame to fix the head's pose.
MIN_RIGID_MARKERS = 3

#: Frames whose visible rigid markers are this close to collinear (smallest-to-largest
#: ratio of the two leading spreads) are flagged: their rotation is ill-defined.
_COLLINEAR_RATIO = 1e-4


@dataclasses.dataclass(frozen=True, eq=False)
class HeadStabilization:
    """A take in the head frame and the per-frame rigid transforms that put it there.

    Attributes:
        take: All markers in the head frame, millimetres; frames that could not be
            stabilized (``valid`` False) are all-NaN.
        transforms: frames × 4 × 4, float64. ``transforms[f]`` = [[R, t], [0, 1]] maps
            frame f's capture coordinates p (mm) to head coordinates R p + t; NaN where
            not valid. Its inverse is the head's pose in the capture volume.
        valid: frames, bool: at least 3 non-collinear rigid markers were visible.
        rms_mm: frames, float64: RMS distance (mm) of the visible rigid markers from the
            reference after the fit (how rigid the "rigid" markers were); NaN if not valid.
        rigid_markers: Names of the rigid markers.
        reference: rigid markers × 3, mm: their positions that define the head frame.
    """

    take: MarkerTake
    transforms: NDArray[np.float64]
    valid: NDArray[np.bool_]
    rms_mm: NDArray[np.float64]
    rigid_markers: tuple[str, ...]
    reference: NDArray[np.float64]

    def head_poses(self) -> NDArray[np.float64]:
        """frames × 4 × 4: the head's pose (head → capture coordinates); NaN where not valid."""
        poses = np.full_like(self.transforms, np.nan)
        ok = self.valid
        rotation_t = np.swapaxes(self.transforms[ok, :3, :3], 1, 2)
        poses[ok, :3, :3] = rotation_t
        poses[ok, :3, 3] = -np.einsum("fij,fj->fi", rotation_t, self.transforms[ok, :3, 3])
        poses[ok, 3] = (0.0, 0.0, 0.0, 1.0)
        return poses


def rigid_fit(
    source: NDArray[np.float64], target: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched weighted least-squares rigid fit (Kabsch): target ≈ R source + t.

    Args:
        source: frames × points × 3.
        target: frames × points × 3 (or points × 3, the same for every frame).
        weights: frames × points, ≥ 0 (0 drops a point; NaN points must have weight 0).
            Each frame needs a positive total weight.

    Returns:
        ``(R, t)``: frames × 3 × 3 proper rotations (det +1) and frames × 3 translations.
    """
    target = np.broadcast_to(target, source.shape)
    w = weights[:, :, None]
    total = w.sum(axis=1)
    src = np.where(w > 0, source, 0.0)
    dst = np.where(w > 0, target, 0.0)
    src_mean = (w * src).sum(axis=1) / total
    dst_mean = (w * dst).sum(axis=1) / total
    src_c = np.where(w > 0, src - src_mean[:, None], 0.0)
    dst_c = np.where(w > 0, dst - dst_mean[:, None], 0.0)
    covariance = np.einsum("fpi,fpj->fij", w * src_c, dst_c)
    u, _, vt = np.linalg.svd(covariance)
    # Flip the least significant axis where the best orthogonal map is a reflection.
    d = np.sign(np.linalg.det(np.einsum("fji,fkj->fik", vt, u)))
    d[d == 0] = 1.0
    corr = np.ones((len(d), 3))
    corr[:, 2] = d
    rotation = np.einsum("fji,fj,fkj->fik", vt, corr, u)
    translation = dst_mean - np.einsum("fij,fj->fi", rotation, src_mean)
    return rotation, translation


def stabilize_head(
    take: MarkerTake,
    rigid_markers: Sequence[str] | Sequence[int],
    *,
    reference_frame: int | None = None,
    reference: NDArray[np.float64] | None = None,
) -> HeadStabilization:
    """Maps every marker of a take into the head frame defined by its rigid markers.

    Args:
        take: The take, capture coordinates, mm.
        rigid_markers: Names or column indices of ≥ 3 markers fixed to the skull.
        reference_frame: The frame whose rigid-marker positions define the head frame
            (all of them must be visible). Default: the first frame where they all are.
        reference: Instead of a frame, the rigid markers' head-frame positions
            (rigid markers × 3, mm), e.g. a neutral pose from the model.

    Returns:
        The stabilized take, the transforms and per-frame fit quality. Frames with
        fewer than 3 visible (or only collinear) rigid markers get NaN transforms and
        ``valid`` False.

    Raises:
        CaptureError: Unknown or too few rigid markers, both references given, or no
            usable reference frame.
    """
    indices = _rigid_indices(take, rigid_markers)
    names = tuple(take.marker_names[i] for i in indices)
    rigid = take.positions[:, indices]  # frames × rigid × 3
    visible = ~np.isnan(rigid[:, :, 0])
    where = take.source or "take"
    if reference is not None and reference_frame is not None:
        raise CaptureError.in_file(where, "give a reference frame or reference positions, not both")
    if reference is None:
        if reference_frame is None:
            complete = np.flatnonzero(visible.all(axis=1))
            if len(complete) == 0:
                raise CaptureError.in_file(
                    where, f"no frame shows all rigid markers {list(names)} to serve as reference"
                )
            reference_frame = int(complete[0])
        if not 0 <= reference_frame < take.n_frames:
            raise CaptureError.in_file(
                where, f"reference frame {reference_frame} is outside 0..{take.n_frames - 1}"
            )
        if not visible[reference_frame].all():
            raise CaptureError.in_file(
                where, f"reference frame {reference_frame} does not show all rigid markers"
            )
        reference = rigid[reference_frame].copy()
    reference = np.asarray(reference, dtype=np.float64)
    if reference.shape != (len(indices), 3) or not np.isfinite(reference).all():
        raise CaptureError.in_file(
            where, f"reference must be {len(indices)} × 3 finite positions, got {reference.shape}"
        )

    valid = (visible.sum(axis=1) >= MIN_RIGID_MARKERS) & ~_collinear(rigid, visible)
    n = take.n_frames
    transforms = np.full((n, 4, 4), np.nan)
    rms = np.full(n, np.nan)
    positions = np.full_like(take.positions, np.nan)
    if valid.any():
        weights = visible[valid].astype(np.float64)
        rotation, translation = rigid_fit(rigid[valid], reference, weights)
        transforms[valid, :3, :3] = rotation
        transforms[valid, :3, 3] = translation
        transforms[valid, 3] = (0.0, 0.0, 0.0, 1.0)
        moved = np.einsum("fij,fmj->fmi", rotation, take.positions[valid]) + translation[:, None]
        positions[valid] = moved
        error = np.linalg.norm(moved[:, indices] - reference, axis=2)
        rms[valid] = np.sqrt(np.nansum(error**2, axis=1) / weights.sum(axis=1))
    return HeadStabilization(
        take=dataclasses.replace(take, positions=positions),
        transforms=transforms,
        valid=valid,
        rms_mm=rms,
        rigid_markers=names,
        reference=reference,
    )


def _rigid_indices(take: MarkerTake, rigid_markers: Sequence[str] | Sequence[int]) -> list[int]:
    where = take.source or "take"
    if all(isinstance(m, str) for m in rigid_markers):
        unknown = [m for m in rigid_markers if m not in take.marker_names]
        if unknown:
            raise CaptureError.in_file(where, f"has no rigid markers named {unknown}")
        indices = take.marker_index([str(m) for m in rigid_markers])
    elif all(isinstance(m, int) for m in rigid_markers):
        indices = [int(m) for m in rigid_markers]
        bad = [i for i in indices if not 0 <= i < take.n_markers]
        if bad:
            raise CaptureError.in_file(
                where, f"rigid marker indices {bad} are outside 0..{take.n_markers - 1}"
            )
    else:
        raise CaptureError.in_file(where, "rigid markers must be all names or all indices")
    if len(set(indices)) < MIN_RIGID_MARKERS:
        raise CaptureError.in_file(
            where, f"head stabilization needs at least {MIN_RIGID_MARKERS} distinct rigid markers"
        )
    return indices


def _collinear(rigid: NDArray[np.float64], visible: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """frames, bool: the visible rigid markers lie (nearly) on a line or a point."""
    w = visible[:, :, None].astype(np.float64)
    count = np.maximum(w.sum(axis=1), 1.0)
    points = np.where(w > 0, rigid, 0.0)
    centred = np.where(w > 0, points - (w * points).sum(axis=1)[:, None] / count[:, None], 0.0)
    spread = np.linalg.svd(centred, compute_uv=False)  # frames × 3, descending
    return np.asarray(spread[:, 1] <= _COLLINEAR_RATIO * spread[:, 0])
